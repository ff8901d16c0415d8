# Thesis 5.3.3, figures 5.31-5.32: goal-conditioned TQC on AntMaze U-maze guided by subgoal trajectories:
# for each goal, the dataset state nearest to it in the SimCLR space (batch 8192, temperature 1.5,
# positives (s_t, s_t+1): figure 5.13), its episode cut there, every 50th state, pruned; the agent is
# conditioned and rewarded (-||f(s') - f(sg)||^2) on its current subgoal and switches by the thesis' rule.
# Trained on the seven evaluation goals; 3 seeds, 20M env steps. Compare figure 5.29 (no subgoals): the
# thesis' agent reached the last two goals sooner and (0,8) consistently, as with the cheated
# representation. Each run also logs figure 5.31 (trajectory, subgoals, a rollout) per evaluation goal.
# PRIVILEGED: the agent trains on the evaluation goals (the goal runs are tagged privileged).
# One chain per seed: represent (the encoder, seed = the chain's) -> goal (goal.encoder wired to it), both
# reading the best-coverage dataset of thesis-explore-dataset (the 100M-step RND dataset of thesis 5.1):
#   gcpi sweep sweeps/thesis/goal_subgoals_eval_goals.yaml      (after thesis-explore-dataset has finished)
# The thesis' final SimCLR model trained 300 epochs; these 100 took it 19 h at batch 8192 (for its 300:
# --set stages.represent.experiment.represent.epochs=300). Cost: 6 trials, the three chains side by side
# on 1.5 GPUs, about 19 h of represent then 17-19 h of goal run (the thesis' times) each; a goal run
# keeps the followable dataset states' encodings on its GPU for the search (up to 100M x 32 float32,
# ~13 GB).
name: thesis-goal-subgoals-eval-goals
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
      goal: {reward: encoder, distance: squared, goals: eval_goals}   # PRIVILEGED: the evaluation goals
      subgoals: {method: trajectory, every: 50}
