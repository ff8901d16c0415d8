# Thesis 5.3.1, figure 5.24: a goal-conditioned policy learned offline, the exploration dataset its only data:
# IQL (expectile 0.8, the AWR temperature beta searched over the thesis' 10, 1 and 0.1), rewarded by -||f(s') - f(g)||^2 in the "cheated" temporal distance
# representation (figure 5.15) or in x,y, conditioned on the evaluation goal (8,0) alone; 3 seeds. The thesis:
# neither the representation distance nor x,y enabled a good policy.
# PRIVILEGED: the cheated negatives read the maze layout and the policy trains on an evaluation goal (both
# runs are tagged privileged).
# One chain per seed: represent (the encoder, seed = the chain's) -> offline (goal.encoder wired to it; the
# x,y trials ignore it), both reading the best-coverage dataset of thesis-explore-dataset (the 100M-step RND
# dataset of thesis 5.1):
#   gcpi sweep sweeps/thesis/offline_iql.yaml      (after thesis-explore-dataset has finished)
# The thesis gives no epoch count for these figures (CQL: 10 minutes an epoch; 20 epochs in its
# preliminary runs): 20 epochs here. Cost: 3 represent and 18 offline trials, each on half a GPU.
name: thesis-offline-iql
seeds: [0, 1, 2]
pipeline: [represent, offline]
max_failures: 3
stages:
  represent:
    resources: {cpu: 2, gpu: 0.5}
    inputs:
      data.dataset: {sweep: thesis-explore-dataset, select: best, metric: explore/coverage, mode: max}
    experiment:
      represent:
        method: temporal_distance
        negatives: cheated          # PRIVILEGED: x,y sampled in the walls
        n_negatives: 10             # figure 5.15
        epochs: 100
        seeds: 1                    # one encoder per chain, of the chain's seed
        report_every: 1000
        evaluate_every: 50000
        checkpoint_every: 10000
      temporal_distance: {n_states: 1000, negative_distance: 1000.0}
  offline:
    resources: {cpu: 2, gpu: 0.5}
    inputs:                         # goal.encoder: wired to this chain's represent run
      data.dataset: {sweep: thesis-explore-dataset, select: best, metric: explore/coverage, mode: max}
    search:
      goal.reward: {grid: [encoder, xy]}
      iql.beta: {grid: [10.0, 1.0, 0.1]}
    experiment:
      env: {agent: ant, maze: umaze}
      offline: {learner: iql, epochs: 20, updates_per_dispatch: 100, report_every: 1000, evaluate_every: 100000,
                checkpoint_every: 50000}
      goal: {distance: squared, goals: eval_goal, goal: [8.0, 0.0]}   # PRIVILEGED: the evaluation goal
      evaluation: {episodes: 10}
