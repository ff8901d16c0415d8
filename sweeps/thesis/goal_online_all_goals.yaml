# Thesis 4.2, figures 4.4-4.6: the online SimCLR reward (temperature 0.1) trained on all seven evaluation goals
# of AntMaze U, without (figure 4.4) and with (figure 4.5) tanh on the encoder's last layer; 3 seeds, 1M steps.
# Figure 4.6 is each run's train/repr_start_goal_distance (the mean z distance from the start to the seven
# goals; plotted per run on a log scale as figures/representation_growth.png): without tanh it keeps growing.
# PRIVILEGED: the agent trains on the evaluation goals.
#   gcpi sweep sweeps/thesis/goal_online_all_goals.yaml
name: thesis-goal-online-all-goals
seeds: [0, 1, 2]
search:
  encoder.tanh: {grid: [false, true]}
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
  goal: {reward: simclr, distance: squared, goals: eval_goals}   # PRIVILEGED: the evaluation goals
