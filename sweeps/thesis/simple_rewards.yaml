# Thesis figure 4.1: goal-conditioned TQC on AntMaze U-maze trained on the one evaluation goal (8, 0),
# rewarded in x,y space, in the full state space, or in a random 3x256 representation; 3 seeds, 1M steps.
name: thesis-simple-rewards
seeds: [0, 1, 2]
search:
  baseline.reward: {grid: [xy, state, random]}
resources: {cpu: 2, gpu: 0.3}       # three trials share one GPU
max_concurrent: 0
max_failures: 3
experiment:
  phase: baseline
  env: {agent: ant, maze: umaze}
  train:
    total_steps: 1000000
    learning_starts: 5000
    checkpoint_every: 50000
    report_every: 5000
  evaluation: {every: 100000, episodes: 10}
  baseline:
    goals: eval_goal
    goal: [8.0, 0.0]
