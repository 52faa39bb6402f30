# The demo config: the demo dossier from generated data, on CPU (`make demo`).
# Small on purpose: a scratch ViT on 64 px crops of 256 px procedural images trains in a
# few minutes on 2 cores. The paper-scale setups are configs/lardv2_dinov2s.yaml and
# configs/lardv2_scratch.yaml.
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
  images_per_domain: 240  # all splits; splits are separated by airport (672 train / 144 test crops)
  synth_size: [256, 256]  # PNG decoding dominates an epoch at 512 px
  crop_size: 64
  patch: 8                # 8 x 8 = 64 patch tokens; the L/R/C cue block is 4 x 4 px
  margin: 8
model:
  img_size: 0             # 0 = data.crop_size
  patch_size: 0           # 0 = data.patch
  embed_dim: 96
  depth: 4
  num_heads: 3
training:
  epochs: 40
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
  n_bootstrap: 200        # image resamples (within domains) for the split's stability; well under a second here
  near_width: 0.05
  stable_agreement: 0.95
reliance:
  n_bootstrap: 200        # the share's interval: same resampling, split recomputed in each resample
  top_n: 20
ooms:
  split: test             # 144 rows -> 288 crops (BOGO + inverse), ~200 to fit and ~86 to evaluate
  lambdas: [0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000]
  # the paper's lambda = 300 in its convention (BCE summed over ~66,000 samples, 0.0045 per sample); on the
  # demo's ~200 training samples it is 1.5 per sample and selects no atom: a finding the dossier states,
  # not one to tune away. The grid shows where atoms enter.
  lambda_ref: 300
  bootstrap: 1000
  knn_k: 5
