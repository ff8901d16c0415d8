# Thesis 4.2, figure 4.3 (its temperatures): the online SimCLR reward of sweeps/thesis/goal_online_rewards.yaml
# at the other temperatures; the thesis found tau "highly volatile", 0.1 the only one to beat the random net
# (that row is in goal_online_rewards.yaml). AntMaze U, trained on (8, 0), 3 seeds, 1M steps.
# PRIVILEGED: the agent trains on an evaluation goal.
#   gcpi sweep sweeps/thesis/goal_online_temperatures.yaml
name: thesis-goal-online-temperatures
seeds: [0, 1, 2]
search:
  simclr.temperature: {grid: [0.01, 0.5, 1.0]}
resources: {cpu: 2, gpu: 0.3}
max_failures: 3
experiment:
  phase: goal
  env: {agent: ant, maze: umaze}
  train:
    total_steps: 1000000
    learning_starts: 5000
    checkpoint_every: 50000
    report_every: 5000
  evaluation: {every: 100000, episodes: 10}
  goal: {reward: simclr, distance: squared, goals: eval_goal, goal: [8.0, 0.0]}   # PRIVILEGED
