# Thesis 5.3.2, figure 5.28: goal-conditioned TQC on AntMaze U-maze rewarded by -||f(s') - f(g)||^2 in the
# standard temporal distance representation (no negatives, figure 5.14; it beat random dataset negatives
# in the thesis' preliminary runs), trained on the seven evaluation goals; 3 seeds, 20M env steps. The
# thesis' agent barely reached (8,8) after 20M steps, worse than the SimCLR baseline of figure 4.5.
# PRIVILEGED: the agent trains on the evaluation goals (the goal runs are tagged privileged).
# One chain per seed: represent (the encoder, seed = the chain's) -> goal (goal.encoder wired to it), both
# reading the best-coverage dataset of thesis-explore-dataset (the 100M-step RND dataset of thesis 5.1):
#   gcpi sweep sweeps/thesis/goal_temporal_eval_goals.yaml      (after thesis-explore-dataset has finished)
# Cost: 6 trials, the three chains side by side on 1.5 GPUs; a 20M-step goal run took the thesis 17-19 h,
# after the represent stage's 100 epochs over the 100M transitions.
name: thesis-goal-temporal-eval-goals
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
        method: temporal_distance
        negatives: none
        epochs: 100
        seeds: 1                    # one encoder per chain, of the chain's seed
        report_every: 1000
        evaluate_every: 50000
        checkpoint_every: 10000
      temporal_distance: {n_states: 1000}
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
      subgoals: {method: none}
