# Thesis 5.3.3, figures 5.34-5.35: goal-conditioned TQC on AntMaze U-maze guided by a high-level policy
# pi(sg | s, g) (3x256 ReLU, 29-d output, in the original state space) pre-trained by eq. 5.6 (MSE, Adam
# 3e-4, batch 512, one pass) on 50M train / 5M test (state, goal, subgoal) tuples of the dataset, the
# subgoals from the trajectory procedure (every 50th state, pruned) in the SimCLR space of figure 5.13
# (batch 8192, temperature 1.5, positives (s_t, s_t+1)); it gives a subgoal every step, on which the agent
# is conditioned and rewarded (-||f(s') - f(sg)||^2). Trained on full states of the exploration dataset as
# goals, evaluated on the seven evaluation goals; 3 seeds, 20M env steps. Figure 5.34 is each goal run's
# pre-training loss (artifacts high_level/loss.png and loss.csv; high_level/*_loss at step 0), figure
# 5.35 its evaluation curves: in the thesis more consistent than figure 5.33 on (4,0) and (8,4),
# slightly worse on (0,8). Not privileged.
# Dataset goals are taken at rest (goals_at_rest, the platform's default): zero velocities, a pose the
# agent can hold; the thesis kept every dimension (--set stages.goal.experiment.goal.goals_at_rest=false).
# One chain per seed: represent (the encoder, seed = the chain's) -> goal (goal.encoder wired to it), both
# reading the best-coverage dataset of thesis-explore-dataset (the 100M-step RND dataset of thesis 5.1):
#   gcpi sweep sweeps/thesis/goal_high_level_policy.yaml        (after thesis-explore-dataset has finished)
# The thesis' final SimCLR model trained 300 epochs; these 100 took it 19 h at batch 8192 (for its 300:
# --set stages.represent.experiment.represent.epochs=300). Cost: 6 trials, the three chains side by side
# on 1.5 GPUs, about 19 h of represent then the pre-training (~98k updates, ~9.8k test batches per loss
# point) and 17-19 h of goal run (the thesis' times) each; pre-training keeps every dataset state and its
# encoding on the GPU (100M x (29 + 32) float32, ~25 GB).
name: thesis-goal-high-level-policy
seeds: [0, 1, 2]
pipeline: [represent, goal]
max_failures: 3
stages:
  represent:
    resources: {cpu: 2, gpu: 0.5}
    inputs:
      data.dataset: {sweep: thesis-explore-dataset, select: best, metric: explore/coverage, mode: max}
    experiment:
      represent:
        method: simclr
        epochs: 100
        seeds: 1                    # one encoder per chain, of the chain's seed
        report_every: 1000
        evaluate_every: 50000
        checkpoint_every: 10000
      simclr: {batch_size: 8192, temperature: 1.5, max_k: 1}      # figure 5.13
  goal:
    resources: {cpu: 2, gpu: 0.5}
    inputs:                         # goal.encoder: wired to this chain's represent run
      data.dataset: {sweep: thesis-explore-dataset, select: best, metric: explore/coverage, mode: max}
    experiment:
      env: {agent: ant, maze: umaze}
      train:
        total_steps: 20000000
        learning_starts: 5000
        buffer_size: 1000000
        report_every: 50000
        checkpoint_every: 1000000
      evaluation: {every: 500000, episodes: 10}
      goal: {reward: encoder, distance: squared, goals: dataset, goals_at_rest: true}
      subgoals: {method: policy, every: 50}
      high_level:
        hidden: [256, 256, 256]
        learning_rate: 3.0e-4
        batch_size: 512
        train_tuples: 50000000
        test_tuples: 5000000
        epochs: 1
