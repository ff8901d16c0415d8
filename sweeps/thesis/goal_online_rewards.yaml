# Thesis 4.2, figure 4.3: goal-conditioned TQC on AntMaze U-maze trained on the one evaluation goal (8, 0),
# rewarded by -||f(s') - f(g)||^2 in an encoder trained online from the replay buffer while the agent learns:
# SimCLR on each update's (s_t, s_t+1) pairs at temperature 0.1 (the thesis' best), inverse dynamics, and the
# random 3x256 net as the control; 3 seeds, 1M steps (figure 4.1's budget). The other temperatures of the
# figure are sweeps/thesis/goal_online_temperatures.yaml. Every encoder is the thesis' 3x256 ReLU (z 32),
# SimCLR's head 1x256 (to 128), temperature 0.1 (the default); both learn on every TQC batch of 512.
# PRIVILEGED: the agent trains on an evaluation goal (the thesis' development setting; runs tagged so).
#   gcpi sweep sweeps/thesis/goal_online_rewards.yaml
name: thesis-goal-online-rewards
seeds: [0, 1, 2]
search:
  goal.reward: {grid: [simclr, inverse_dynamics, random]}
resources: {cpu: 2, gpu: 0.3}       # three trials share one GPU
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
  goal: {distance: squared, goals: eval_goal, goal: [8.0, 0.0]}   # PRIVILEGED: the evaluation goal
