# The PointMaze U-maze twin of sweeps/thesis/offline_tqc.yaml (thesis 5.3.1), sized for a 2-core machine: the
# whole chain per seed, explore (RND, the demo's 20k steps of 300-step episodes) -> represent (the "cheated"
# temporal distance, 10 negatives in the walls; 2x64) -> offline (tqc on that dataset, conditioned on (8,0),
# the reward in that encoder's space or in x,y; networks 2x64 instead of 2x256), 3 seeds:
#   gcpi sweep sweeps/thesis/offline_tqc_pointmaze.yaml
# PRIVILEGED as the AntMaze sweep: cheated negatives, and an evaluation goal to train on.
name: thesis-offline-tqc-pointmaze
seeds: [0, 1, 2]
pipeline: [explore, represent, offline]
max_failures: 1
stages:
  explore:
    resources: {cpu: 1}
    experiment:
      env: {agent: point, maze: umaze, max_episode_steps: 300}
      tqc: {hidden: [64, 64], batch_size: 128}
      rnd: {target_hidden: [64, 64], predictor_hidden: [64, 64], feature_dim: 32}
      train: {total_steps: 20000, learning_starts: 1000, utd: 0.25, report_every: 2000, checkpoint_every: 10000,
              buffer_size: 20000}
      explore: {method: rnd, plot_every: 0}
  represent:
    resources: {cpu: 1}
    experiment:                     # data.dataset: wired to this chain's explore run
      data: {eval_states: 5000}
      represent: {method: temporal_distance, negatives: cheated, n_negatives: 10, epochs: 5, report_every: 50,
                  checkpoint_every: 500, probe_retention: false}
      encoder: {hidden: [64, 64]}
      temporal_distance: {n_states: 300, negative_distance: 300.0}
  offline:
    resources: {cpu: 1}
    search:
      goal.reward: {grid: [encoder, xy]}
    experiment:                     # goal.encoder: this chain's represent run; data.dataset: its explore run
      env: {agent: point, maze: umaze, max_episode_steps: 300}
      offline: {learner: tqc, epochs: 300, updates_per_dispatch: 100, report_every: 1000, evaluate_every: 5000,
                checkpoint_every: 5000}
      goal: {distance: squared, goals: eval_goal, goal: [8.0, 0.0]}   # PRIVILEGED: the evaluation goal
      tqc: {hidden: [64, 64], batch_size: 256}
      evaluation: {episodes: 10}
