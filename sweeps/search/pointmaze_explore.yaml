# A PointMaze U-maze exploration dataset for the searches of this folder: RND for 30k steps, 300-step
# episodes, one trial (about 3 minutes on a 2-core laptop). Its trial run's dataset is the input:
#   gcpi sweep sweeps/search/pointmaze_explore.yaml   # then `gcpi ledger --sweep pointmaze-explore` for its run id
name: pointmaze-explore
seeds: [0]
resources: {cpu: 2}
experiment:
  phase: explore
  env: {agent: point, maze: umaze, max_episode_steps: 300}
  tqc: {hidden: [64, 64], batch_size: 128}
  rnd: {target_hidden: [64, 64], predictor_hidden: [64, 64], feature_dim: 32}
  train: {total_steps: 30000, learning_starts: 1000, utd: 0.25, report_every: 5000, checkpoint_every: 10000,
          buffer_size: 30000}
  explore: {method: rnd, plot_every: 0}
