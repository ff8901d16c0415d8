# A small chained pipeline on PointMaze U-maze: explore (RND) -> represent, 2 seeds, each seed's chain in
# order (a stage starts when its own seed's upstream run has finished; the two chains run side by side).
# The represent stage is searched: the temporal distance without and with random negatives (thesis
# 5.2.2), so each explore dataset feeds two represent trials. `gcpi resume pipeline-pointmaze` continues a killed pipeline where
# it stopped; the parent run's pipeline/chains.txt lists each chain's runs. About 8 minutes on 2 cores.
name: pipeline-pointmaze
seeds: [0, 1]
pipeline: [explore, represent]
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
    search:
      represent.negatives: {grid: [none, random]}
    experiment:                     # data.dataset: wired to this chain's explore run
      data: {eval_states: 5000}
      represent: {method: temporal_distance, epochs: 5, report_every: 50, checkpoint_every: 500, probe_retention: false}
      encoder: {hidden: [64, 64]}
      temporal_distance: {n_states: 300}
