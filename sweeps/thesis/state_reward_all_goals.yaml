# Thesis figure 4.2: goal-conditioned TQC on AntMaze U-maze trained on all seven evaluation goals with
# distances in the full state space; 3 seeds, 1M steps.
name: thesis-state-reward-all-goals
seeds: [0, 1, 2]
resources: {cpu: 2, gpu: 0.3}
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
    reward: state
    goals: eval_goals
