# Thesis 5.1: the exploration dataset every later phase learns from: RND on AntMaze U-maze for 100M env
# steps (~26 GB of transitions in <workdir>/datasets/<run id>, memory-mapped by the readers). Later
# phases refer to it as run:<run id>/dataset (the manifest and location.json logged with the run).
name: thesis-explore-dataset
seeds: [0]
resources: {cpu: 2, gpu: 0.5}
max_failures: 5
experiment:
  phase: explore
  env: {agent: ant, maze: umaze}
  train:
    total_steps: 100000000
    learning_starts: 5000
    buffer_size: 1000000
    report_every: 50000
    checkpoint_every: 1000000
  explore: {method: rnd, plot_every: 5000000, shard_size: 1000000}
