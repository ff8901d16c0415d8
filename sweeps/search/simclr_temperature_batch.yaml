# An Optuna search (TPE, seeded) over SimCLR's temperature (log-uniform 0.01-2) and batch size (512 to
# 16384, powers of two) maximising the represent phase's geodesic gain, the geodesic score's gain over raw
# x,y's (0 = x,y, 1 = the geodesic; x,y alone scores 0.85 on the score) (thesis 5.2.1 ablated these one
# at a time, by hand). 3 seeds of each config train in one vmap; the trial's score is their mean. ASHA
# stops a trial whose score after 200 updates (and 400, 800) is in the worse half. Give an explore run's dataset:
#   gcpi sweep sweeps/search/pointmaze_explore.yaml    # a PointMaze U-maze RND dataset, ~3 min here
#   gcpi sweep sweeps/search/simclr_temperature_batch.yaml --set experiment.data.dataset=run:<explore run id>/dataset
# The study is kept in <workdir>/optuna.db: `gcpi resume simclr-temperature-batch` continues it. At the end
# the parent run holds the best config (best/best.yaml: `gcpi run` it), its tags and Optuna's plots.
# Sized for PointMaze (an epoch of batch 16384 is two updates there: epochs count, as in the thesis); for
# the AntMaze dataset raise epochs to 100 and give each trial a GPU. Memory: SimCLR's 2N x 2N logits at
# batch 16384 take 31 GB for 3 vmapped seeds (10.5 GB for one): on a 24 GB machine add
# --set experiment.represent.seeds=1.
name: simclr-temperature-batch
seeds: [0]
resources: {cpu: 1}
max_concurrent: 1
search:
  algorithm: optuna
  metric: geodesic_gain
  mode: max
  num_samples: 12
  seed: 0
  space:
    simclr.temperature: {loguniform: [0.01, 2.0]}
    simclr.batch_size: {choice: [512, 1024, 2048, 4096, 8192, 16384]}
  pruner: {algorithm: asha, grace_period: 200, max_t: 800, reduction_factor: 2}
experiment:
  phase: represent
  data: {eval_states: 5000}
  represent: {method: simclr, epochs: 20, seeds: 3, report_every: 20, evaluate_every: 200,
              checkpoint_every: 200, probe_retention: false}
  encoder: {hidden: [256, 256, 256]}
