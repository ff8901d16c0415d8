# Thesis 5.2.2 (figures 5.18-5.21): the GMM of the dataset's states, a grid over n_components
# {100, 300, 500} x covariance {full, spherical, diag, tied}, 200 EM iterations on 1M dataset states,
# ranked by BIC. One trial per grid point and one seed for all (the same 1M-state subsample, so the
# BICs compare); each trial logs gmm/bic and leaves its mixture as the gmm/ artifact (arrays, no pickle).
#   gcpi sweep sweeps/thesis/gmm_grid.yaml --set experiment.data.dataset=run:<explore run id>/dataset
# The thesis' best, 500 full components, took about 54 hours; diag about 17.
name: thesis-gmm-grid
seeds: [0]
search:
  gmm.n_components: {grid: [[100], [300], [500]]}
  gmm.covariance_types: {grid: [[full], [spherical], [diag], [tied]]}
resources: {cpu: 4}
max_failures: 1
experiment:
  phase: represent
  represent: {method: gmm, probe_retention: false}
  gmm: {max_iter: 200, max_samples: 1000000}
