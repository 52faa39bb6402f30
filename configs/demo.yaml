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
  stages: [provenance, qualification, data, training, embeddings, ksvd, codes, content_style, reliance, ablation, concepts, gallery, ooms]
  device: cpu
  threads: 1            # 1 compute thread + 1 DataLoader worker keeps both cores busy without stalls
data:
  source: synth
  # the fractions cut the 59 airports (no airport shared between splits) and images_per_domain;
  # images_per_split replaces the image count of the splits it names, on the same airports.
  # 600 x [0.28, 0.12, 0.60]: train 17 airports, 168 images per domain (672 crops; the training
  # cost of the earlier demo, whose model it reproduces), val 7 airports, 72 (288 crops; only the
  # dictionary pool and the galleries). test: 35 unseen airports, 1200 images per domain (4800 crops)
  # instead of 360: the content/style split's class stability grows slowly with the sample
  # (0.66-0.72 at 360, 0.80-0.82 at 1200, 0.82-0.87 at 1500, 0.85-0.88 at 1800; two K-SVD seeds
  # on the same model), the content-share interval stays under +-0.05 from 1200 on, and the OOMS
  # fit gets 6720 samples. 1200 meets the 0.8 aim only just; 1500 would clear it but left make demo
  # too close to its 6 minutes (5.8 measured from a fresh clone): docs/demo-levers.md
  images_per_domain: 600
  split_fractions: [0.28, 0.12, 0.60]
  images_per_split: {test: 1200}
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
  splits: [train, val, test]  # chosen when the test split was 360 images per domain, too small a pool alone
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
ablation:
  # item ablation.atoms: the 30 most relied-on atoms and 30 random other classed atoms, each removed
  # and scrubbed; about two extra readouts of the head over the split (measured: see docs/method.md 13)
  n_causal_atoms: 30
  n_bootstrap: 200        # per-atom intervals; one matrix product per atom set
  resample: pose          # as content_style
ooms:
  split: test             # 4800 rows -> 9600 crops (BOGO + inverse), 6720 to fit and 2880 to evaluate
  lambdas: [0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000]
  # The reference penalty keeps the paper's strength per training sample. The paper's lambda = 300 is in
  # the summed convention: BCE summed over its training samples, which are 70% of its 47,472 test images,
  # each giving a BOGO and an inverse-BOGO crop: 0.7 x 2 x 47,472 = 66,460.8 (~66,461) samples, so
  # 300 / 66,460.8 = 0.0045139 per sample. Here, on 6720 training samples, that is lambda = 30.33 summed.
  # (lambda_ref = 300 summed, 0.045 per sample here, is ten times the paper's strength and selects no atom.)
  lambda_ref_per_sample: 0.0045139
  # the generator renders each camera pose in all four domains: those four rows (and each row's two
  # crops) are one dependence group, kept on one side of the split and resampled together
  group_by: pose
  bootstrap: 1000
  knn_k: 5
