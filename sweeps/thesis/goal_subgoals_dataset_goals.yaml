# Thesis 5.3.3, figure 5.33: goal-conditioned TQC on AntMaze U-maze guided by subgoal trajectories (the
# dataset trajectory nearest to the goal in the SimCLR space of figure 5.13 (batch 8192, temperature 1.5,
# positives (s_t, s_t+1)), every 50th state, pruned; rewarded -||f(s') - f(sg)||^2 on the current subgoal),
# trained on full 29-d states of the exploration dataset as goals (subgoals planned at each reset) and
# evaluated on the seven evaluation goals; 3 seeds, 20M env steps. The first setup of the thesis in which
# the agent reached or came close to all evaluation goals without training on them (less consistently
# than figure 5.32; (0,8) with a high std). Compare figure 5.30 (no subgoals). Not privileged.
# Dataset goals are taken at rest (goals_at_rest, the platform's default): zero velocities, a pose the
# agent can hold; the thesis kept every dimension (--set stages.goal.experiment.goal.goals_at_rest=false).
# One chain per seed: represent (the encoder, seed = the chain's) -> goal (goal.encoder wired to it), both
# reading the best-coverage dataset of thesis-explore-dataset (the 100M-step RND dataset of thesis 5.1):
#   gcpi sweep sweeps/thesis/goal_subgoals_dataset_goals.yaml   (after thesis-explore-dataset has finished)
# The thesis' final SimCLR model trained 300 epochs; these 100 took it 19 h at batch 8192 (for its 300:
# --set stages.represent.experiment.represent.epochs=300). Cost: 6 trials, the three chains side by side
# on 1.5 GPUs, about 19 h of represent then 17-19 h of goal run (the thesis' times) each; a goal run
# keeps the followable dataset states' encodings on its GPU for the search (up to 100M x 32 float32,
# ~13 GB).
name: thesis-goal-subgoals-dataset-goals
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
      subgoals: {method: trajectory, every: 50}
