# `make demo`: the baseline (thesis 4.1) on PointMaze U-maze, two seeds in parallel on the local Ray,
# logged to the embedded MLflow ledger in ./gcpi-runs. The goal-conditioned TQC is rewarded in x,y space
# (r = -||xy(s') - xy(g)||^2) and trained towards the evaluation goal (8, 0), as in figure 4.1; it is
# evaluated on all seven U-maze goals. Sized to finish in a few minutes on a 2-core laptop.
name: demo
seeds: [0, 1]
resources: {cpu: 1, gpu: 0}
max_failures: 2
experiment:
  phase: baseline
  env: {agent: point, maze: umaze, max_episode_steps: 300}
  tqc: {batch_size: 256}
  train:
    total_steps: 12000
    learning_starts: 2000
    report_every: 1000
    checkpoint_every: 4000
    buffer_size: 100000
  evaluation: {every: 4000, episodes: 10}
  baseline: {reward: xy, goals: eval_goal, goal: [8.0, 0.0]}
