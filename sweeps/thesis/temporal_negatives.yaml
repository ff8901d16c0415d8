# Thesis 5.2.2, figures 5.14-5.21: the temporal distance (one 1000-step episode per batch, eq. 2.15)
# without negatives and with 50 negatives per batch at a target distance of 1000: cheated (x,y in the
# blocked middle, PRIVILEGED: tagged gcpi.privileged), random dataset states, uniform in the widened
# box, and GMM-scored (the 20% least likely of uniform samples). 3 seeds in one vmap per variant.
#   gcpi sweep sweeps/thesis/temporal_negatives.yaml --set experiment.data.dataset=run:<explore run id>/dataset \
#       --set experiment.represent.gmm_model=run:<best gmm_grid trial>/gmm
# Without gmm_model the gmm variant fits the thesis' best mixture (500 full components) itself first.
# The thesis' cheated runs used 10 negatives (figure 5.15); the others 50.
name: thesis-temporal-negatives
seeds: [0]
search:
  represent.negatives: {grid: [none, cheated, random, uniform, gmm]}
resources: {cpu: 2, gpu: 0.5}
max_failures: 3
experiment:
  phase: represent
  represent:
    method: temporal_distance
    n_negatives: 50
    epochs: 100
    seeds: 3
    report_every: 1000
    evaluate_every: 50000
    checkpoint_every: 10000
  temporal_distance: {n_states: 1000, negative_distance: 1000.0}
  gmm: {n_components: [500], covariance_types: [full], max_samples: 1000000, max_iter: 200}
