# The GMM of the dataset's states (thesis 5.2.2, figures 5.18-5.21) as an Optuna grid study: every
# (n_components, covariance type) pair is one trial, BIC minimised; Optuna's grid sampler takes each point
# once, in a seeded order, and `gcpi resume gmm-bic` continues a killed study with the points left.
#   gcpi sweep sweeps/search/gmm.yaml --set experiment.data.dataset=run:<explore run id>/dataset
# The best trial's mixture is its gmm/ artifact (the parent run's gcpi.best.run_id names it): pass it to
# the temporal distance's GMM negatives as represent.gmm_model=run:<that run>/gmm. The thesis' grid, on
# 1M AntMaze states, took 17 h (diag) to 54 h (500 full components) per point.
name: gmm-bic
seeds: [0]
resources: {cpu: 2}
search:
  algorithm: optuna
  metric: gmm/bic
  mode: min
  num_samples: 12
  seed: 0
  space:
    gmm.n_components: {grid: [[100], [300], [500]]}
    gmm.covariance_types: {grid: [[full], [spherical], [diag], [tied]]}
experiment:
  phase: represent
  represent: {method: gmm, probe_retention: false}
  gmm: {max_iter: 200, max_samples: 1000000}
