# Thesis 5.1, figures 5.1-5.6: prior intrinsic exploration of AntMaze U-maze with RND, NovelD, E3B and
# NovelD+E3B (TQC as in chapter 4, pure intrinsic reward), 3 seeds each, 10M env steps. Every run
# records its whole dataset (<workdir>/datasets/<run id>) and logs coverage, cells reached, escapes,
# flips and the intrinsic reward over steps, and the visitation / density maps and the coverage curve
# under plots/. Add `random` to the grid for the uniform-random control.
name: thesis-explore-methods
seeds: [0, 1, 2]
search:
  explore.method: {grid: [rnd, noveld, e3b, noveld_e3b]}
resources: {cpu: 2, gpu: 0.25}      # four trials share one GPU
max_concurrent: 0
max_failures: 3
experiment:
  phase: explore
  env: {agent: ant, maze: umaze}    # 1000-step episodes, start noise +-0.1
  train:
    total_steps: 10000000
    learning_starts: 5000
    buffer_size: 1000000
    report_every: 10000
    checkpoint_every: 250000        # each checkpoint also seals a dataset shard
  explore: {plot_every: 500000, shard_size: 1000000}
