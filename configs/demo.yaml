# The demo config: the demo dossier from generated data, on CPU (`make demo`).
# Small on purpose: a scratch ViT on 64 px crops of 256 px procedural images trains in a
# few minutes on 2 cores. The paper-scale setups are configs/lardv2_dinov2s.yaml and
# configs/lardv2_scratch.yaml. The settings below were chosen from measured runs (crop size,
# width, training images against epochs, evaluation size): docs/demo-levers.md has the table.
project:
  title: Demo certification evidence dossier
  system: Vision-based landing aid - runway corner detector (demo)
  model: small ViT (width 96, depth 4) trained from scratch + soft-argmax head
  dataset: procedural LARDv2-format approaches, four visual domains
run:
  seed: 0
  stages: [provenance, qualification, data, training, embeddings, ksvd, codes, content_style, reliance, ablation, gallery, ooms]
  device: cpu
  threads: 1            # 1 compute thread + 1 DataLoader worker keeps both cores busy without stalls
data:
  source: synth
  # all splits; the fractions cut both the 59 airports and the images, and no airport is shared
  # between splits. 600 x [0.28, 0.12, 0.60] keeps the training split of 240 x 70 % (17 airports,
  # 672 crops; training cost unchanged) and gives 1440 test crops on 35 unseen airports: the split's
  # stability, the content-share interval (+-0.02 instead of +-0.09) and the OOMS fit (2016 samples
  # instead of 202) need the sample; generating and coding it costs ~30 s on idle cores.
  # val (7 airports, 288 crops) feeds only the dictionary pool and the galleries.
  images_per_domain: 600
  split_fractions: [0.28, 0.12, 0.60]
  synth_size: [256, 256]  # PNG decoding dominates an epoch at 512 px
  crop_size: 64
  patch: 8                # 8 x 8 = 64 patch tokens; the L/R/C cue block is 4 x 4 px
  # 112 px through 14 px patches (same 64 tokens, same cost) gave a more stable split but missed the
  # accuracy check (median 0.34 of the baseline; 0.325 with width 128): docs/demo-levers.md
  margin: 8
model:
  img_size: 0             # 0 = data.crop_size
  patch_size: 0           # 0 = data.patch
  embed_dim: 96
  depth: 4
  num_heads: 3            # width 128 at 64 px: less accurate in 40 epochs (0.36) and ~1.3x the time
training:
  epochs: 40              # 2x the images at 20 epochs (same steps) missed the accuracy check (0.302)
  warmup_epochs: 2
  batch_size: 16
  lr: 2.0e-3
  num_workers: 1
  curve_eval_samples: 64
embeddings:
  splits: [train, val, test]  # the demo's test split alone is too small a dictionary pool
ksvd:
  n_atoms: 192            # K = 2 d (overcomplete)
  nnz: 8
  batch_size: 1024
  epochs: 3
codes:
  splits: [test, val]     # every non-cue patch token of both: 63 per crop, a few seconds in all
  stats_split: test
  gallery_split: val
  n_viz: 4
  batch_size: 64
content_style:
  n_bootstrap: 200        # resamples for the split's stability; well under a second here
  # the generator renders each camera pose in all four domains: resample poses (all four renderings
  # together), not images within domains, which would turn pose-to-pose variation into domain variation
  resample: pose
  near_width: 0.05
  stable_agreement: 0.95
reliance:
  n_bootstrap: 200        # the share's interval: split recomputed in each resample
  resample: pose          # as content_style
  top_n: 20
ooms:
  split: test             # 1440 rows -> 2880 crops (BOGO + inverse), 2016 to fit and 864 to evaluate
  lambdas: [0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000]
  # the paper's lambda = 300 in its convention (BCE summed over ~66,000 samples, 0.0045 per sample); on the
  # demo's 2016 training samples it is 0.15 per sample and selects no atom: a finding the dossier states,
  # not one to tune away. The grid shows where atoms enter (at lambda ~9, the paper's per-sample value, ~35).
  lambda_ref: 300
  # the generator renders each camera pose in all four domains: those four rows (and each row's two
  # crops) are one dependence group, kept on one side of the split and resampled together
  group_by: pose
  bootstrap: 1000
  knn_k: 5
