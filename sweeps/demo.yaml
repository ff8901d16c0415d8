# `make demo`: the whole GC-pi pipeline (thesis chapter 5) on PointMaze U-maze, two seeds, each seed's chain
# run in order on the local Ray (the two chains side by side), logged to the embedded MLflow ledger in
# ./gcpi-runs:
#   explore    RND-driven TQC records every transition of 20k steps (thesis 5.1)
#   represent  the temporal distance with random dataset states as negatives, on that dataset (thesis 5.2.2)
#   goal       goal-conditioned TQC rewarded -||f(s') - f(g)||^2 in that encoder's space, trained on full
#              states drawn from the dataset, never on the evaluation goals (thesis 5.3.2); evaluated on
#              all seven U-maze goals, 10 episodes each
# Sized for a 2-core laptop (about 10 minutes): networks of 2x64 instead of the thesis' 2x256 (TQC) and
# 3x256 (encoder), 300-step episodes, 5 represent epochs, 150k goal steps (the thesis: 20M on AntMaze).
# benchmarks/pipeline_pointmaze.py runs it longer, beside the state- and x,y-reward baselines.
name: demo
seeds: [0, 1]
pipeline: [explore, represent, goal]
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
      represent: {method: temporal_distance, negatives: random, epochs: 5, report_every: 50, checkpoint_every: 500,
                  probe_retention: false}
      encoder: {hidden: [64, 64]}
      temporal_distance: {n_states: 300}
  goal:
    resources: {cpu: 1}
    experiment:                     # goal.encoder: this chain's represent run; data.dataset: its explore run
      env: {agent: point, maze: umaze, max_episode_steps: 300}
      tqc: {hidden: [64, 64], batch_size: 256}
      train: {total_steps: 150000, learning_starts: 2000, utd: 1.0, report_every: 5000, checkpoint_every: 30000,
              buffer_size: 150000}
      evaluation: {every: 30000, episodes: 10}
      goal: {reward: encoder, goals: dataset}
