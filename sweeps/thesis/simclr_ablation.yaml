# Thesis 5.2.1, figures 5.7-5.12: SimCLR on the exploration dataset, ablating one hyper-parameter at a
# time from the default of chapter 4.2 (batch 512, temperature 0.1, positives (s_t, s_t+1), encoder
# 3x256, head 1x256, Adam 3e-4): temperature 0.01 / 1.0 / 1.5, batch 16384, 4 consecutive states; 3
# seeds in one vmap per variant. Each trial logs the geodesic score, leakage, wall ratio, heatmaps,
# retention curves and its encoder. Give the dataset of an explore run:
#   gcpi sweep sweeps/thesis/simclr_ablation.yaml --set experiment.data.dataset=run:<explore run id>/dataset
# (batch 16384 is a 4 GiB similarity matrix: the thesis' 100 epochs took 39 hours on its GPU.)
name: thesis-simclr-ablation
seeds: [0]
search:
  simclr:
    grid:
      - {}                          # the default
      - {temperature: 0.01}
      - {temperature: 1.0}
      - {temperature: 1.5}
      - {batch_size: 16384}
      - {max_k: 4}
resources: {cpu: 2, gpu: 0.5}
max_failures: 3
experiment:
  phase: represent
  represent:
    method: simclr
    epochs: 100
    seeds: 3                        # seeds 0, 1, 2 of each variant in one vmap
    report_every: 1000
    evaluate_every: 50000
    checkpoint_every: 10000
