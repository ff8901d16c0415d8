# The PointMaze U-maze twin of sweeps/thesis/goal_online_rewards.yaml, sized for a 2-core machine: the point mass in
# 300-step episodes, TQC 2x64 at batch 256 (so the online encoder learns on 256 pairs a batch), the encoder
# 3x64 and SimCLR's head 1x64, 100k steps, 2 seeds; everything else as the AntMaze sweep.
#   gcpi sweep sweeps/thesis/goal_online_rewards_pointmaze.yaml
# PRIVILEGED as the AntMaze sweep: the agent trains on evaluation goals.
name: thesis-goal-online-rewards-pointmaze
seeds: [0, 1]
search:
  goal.reward: {grid: [simclr, inverse_dynamics, random]}
resources: {cpu: 1}
max_failures: 3
experiment:
  phase: goal
  env: {agent: point, maze: umaze, max_episode_steps: 300}
  tqc: {hidden: [64, 64], batch_size: 256}
  train:
    total_steps: 100000
    learning_starts: 1000
    checkpoint_every: 20000
    report_every: 2000
    buffer_size: 100000
  evaluation: {every: 20000, episodes: 10}
  goal: {distance: squared, goals: eval_goal, goal: [8.0, 0.0]}   # PRIVILEGED: the evaluation goal
  encoder: {hidden: [64, 64, 64]}
  simclr: {projection_hidden: [64]}
