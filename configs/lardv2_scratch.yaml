# Paper-scale scratch variant (GPU): the same ViT-S/14 layout, randomly initialised, 60 epochs,
# and every analysis of the paper on its settings (K = 512, k = 8, n_viz = 4, the codes of the
# test split, the OOMS sweep with the paper's lambda = 300), as configs/lardv2_dinov2s.yaml.
# Compare with configs/lardv2_dinov2s.yaml (pretrained, 30 epochs); paper Table I:
# pretrained 4.4 / 1.9 px, scratch 7.4 / 3.2 px (test MAE / median).
#
# Cost of each stage on one GPU: as configs/lardv2_dinov2s.yaml lists them (same model size, same
# analyses; ESTIMATES, no GPU run of either config has been made yet), except training, which runs
# 60 epochs instead of 30: loader-bound, estimate 2-6 min per epoch of 66,000 crops, 2-6 h in all.
# The analysis stages cost the same as there; on a scratch model the galleries and the content/style
# split read a backbone that learned only from LARDv2.
project:
  title: Certification evidence dossier - LARDv2, ViT-S/14 from scratch
  model: ViT-S/14 (DINOv2 layout, random init) + soft-argmax head
  dataset: LARDv2
run:
  seed: 0
  stages: [provenance, qualification, data, training, embeddings, ksvd, codes, content_style, reliance, ablation, concepts, gallery, ooms]
  device: auto
  threads: 0
data:
  source: lard
  path: LARDv2
  crop_size: 224
  patch: 14
  margin: 8
model:
  img_size: 224
  patch_size: 14
  embed_dim: 384
  depth: 12
  num_heads: 6
  mlp_ratio: 4.0
  num_register_tokens: 0
  layerscale_init: 1.0
  pretrained: ""
training:
  epochs: 60
  warmup_epochs: 5
  batch_size: 64
  lr: 5.0e-4
  backbone_lr_mult: null   # 1.0 for a scratch backbone
  weight_decay: 1.0e-4
  huber_delta_px: 8
  grad_clip: 1.0
  amp: true
  num_workers: 8
  eval_batch_size: 256
  curve_eval_samples: 512   # held in memory (3 x 224 x 224 float32 each, ~0.3 GB)
embeddings:
  # the paper's dictionary pool: the test split only, CLS + the 4 top-alpha patches per image
  # (47,472 x 5 = 237,360 tokens, 365 MB float32). One forward pass over the test crops.
  splits: [test]
  pool_patches: 4
  batch_size: 256
ksvd:
  # K = 512, k = 8, batch 8192, 3 epochs (paper). ksvd.backend auto: torch on a CUDA device, numpy +
  # numba on the CPU (2.3 min for 237,360 tokens on 2 loaded cores: docs/paper-scale.md).
  n_atoms: 512
  nnz: 8
  batch_size: 8192
  epochs: 3
codes:
  # the codes of the test split: every non-cue token of 47,472 crops, 47,472 x 255 = 12.1 M tokens
  # x k = 8 (uint16 index + float16 value: ~0.39 GB, 0.44 GB with the image / patch ids). LARDv2 has no val
  # split, so the galleries' top coefficients come from the test split too.
  splits: [test]
  stats_split: test
  gallery_split: test
  n_viz: 4
  batch_size: 256
content_style:
  n_bootstrap: 200
  # real LARD frames of one approach are not independent: resample whole approaches
  resample: scenario
reliance:
  n_bootstrap: 200
  resample: scenario
ablation:
  split: test
  batch_size: 256
  n_causal_atoms: 30
  n_bootstrap: 200
  resample: scenario
concepts:
  # atoms' concept labels on the codes of the test split (label-derived concept maps for real
  # LARDv2, the generator's maps for generated data); CPU, the codes already stored
  n_bootstrap: 200
  resample: scenario
gallery:
  top_n: 4
  n_patches: 4            # = codes.n_viz
ooms:
  split: test             # 47,472 rows -> BOGO + inverse crops, 70 % (~66,461) to fit
  lambdas: [0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000]
  # The paper's lambda = 300 is summed over its ~66,461 training samples (0.7 x 2 x 47,472), i.e.
  # 300 / 66,460.8 = 0.0045139 per sample (docs/method.md, OOMS monitor). The per-sample form keeps
  # that strength whatever the rows with no inverse crop leave: on the full LARDv2 test split it is
  # lambda = 300 summed, the paper's value.
  lambda_ref_per_sample: 0.0045139
  group_by: scenario      # the frames of one approach stay on one side of the split
  bootstrap: 1000
  batch_size: 256
