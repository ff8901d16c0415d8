# Thesis 4.3, figure 4.7: DISCERN's goal buffers (size 1024, p_replace = p_add_non_diverse = 0.001) as the
# source of training goals, random against diverse, with the reward of figure 4.5 (online SimCLR at
# temperature 0.1, tanh on the encoder); AntMaze U, 3 seeds, 1M steps. Figure 4.7 is each run's
# train/goal_start_distance and train/goal_final_distance (x, y distance to the buffer goal at an episode's
# first and last step) and goal_buffer/coverage. Nothing privileged: goals are visited states only.
#   gcpi sweep sweeps/thesis/goal_discern.yaml
name: thesis-goal-discern
seeds: [0, 1, 2]
search:
  goal.discern: {grid: [random, diverse]}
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
  goal: {reward: simclr, distance: squared, goals: discern, discern_size: 1024, p_replace: 0.001,
         p_add_non_diverse: 0.001}
  encoder: {tanh: true}
