# Thesis 5.3.2, figure 5.30: goal-conditioned TQC on AntMaze U-maze rewarded by -||f(s') - f(g)||^2 in the
# "cheated" temporal distance representation (10 negatives with x,y in the blocked middle, figure 5.15),
# trained on full 29-d states of the exploration dataset as goals and evaluated on the seven evaluation
# goals; 3 seeds, 20M env steps. The thesis' agent learned with high variance and did not reach even
# (8,0) consistently: without subgoals, dataset goals are too hard.
# PRIVILEGED: the cheated negatives read the maze layout (the represent runs are tagged privileged); the
# agent never sees the evaluation goals.
# Dataset goals are taken at rest (goals_at_rest, the platform's default): zero velocities, a pose the
# agent can hold; the thesis kept every dimension (--set stages.goal.experiment.goal.goals_at_rest=false).
# One chain per seed: represent (the encoder, seed = the chain's) -> goal (goal.encoder wired to it), both
# reading the best-coverage dataset of thesis-explore-dataset (the 100M-step RND dataset of thesis 5.1):
#   gcpi sweep sweeps/thesis/goal_cheated_dataset_goals.yaml    (after thesis-explore-dataset has finished)
# Cost: 6 trials, the three chains side by side on 1.5 GPUs; a 20M-step goal run took the thesis 17-19 h,
# after the represent stage's 100 epochs over the 100M transitions.
name: thesis-goal-cheated-dataset-goals
seeds: [0, 1, 2]
pipeline: [represent, goal]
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
  goal:
    resources: {cpu: 2, gpu: 0.5}
    inputs:                         # goal.encoder: wired to this chain's represent run
      data.dataset: {sweep: thesis-explore-dataset, select: best, metric: explore/coverage, mode: max}
    experiment:
      env: {agent: ant, maze: umaze}
      train:
        total_steps: 20000000
        learning_starts: 5000
        buffer_size: 1000000
        report_every: 50000
        checkpoint_every: 1000000
      evaluation: {every: 500000, episodes: 10}
      goal: {reward: encoder, distance: squared, goals: dataset, goals_at_rest: true}
      subgoals: {method: none}
