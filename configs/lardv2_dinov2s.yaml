# Paper-scale setup (GPU): DINOv2 ViT-S/14 backbone from a LOCAL file, 224 px crops, 30 epochs,
# and every analysis of the paper on its settings (K = 512, k = 8, n_viz = 4, the codes of the
# test split, the OOMS sweep with the paper's lambda = 300).
#
# Nothing is downloaded. Put the official checkpoint next to this file (or give an absolute
# path), e.g. dinov2_vits14_pretrain.pth from facebookresearch/dinov2 (ViT-S/14, 22.06 M
# parameters; the *_reg4 variant with 4 register tokens works too). The architecture is read
# from its keys; the backbone learning rate is 0.1 x lr (training.backbone_lr_mult: null).
# The scratch variant of Table I is configs/lardv2_scratch.yaml. The same pipeline at a size
# that runs on 2 CPU cores, on generated data and a random checkpoint: configs/paper_rehearsal.yaml.
#
# Cost of each stage on one GPU at paper scale (47,472 test images; T training images per epoch).
# No GPU run of this config has been made yet: every GPU figure below is an ESTIMATE, from the
# measured forward cost (ViT-S/14 at 224 px: 11.0 GFLOP per crop, torch's flop counter; ~3x that
# per training crop) at an assumed ~50 TFLOP/s sustained bf16 on a 24 GB card, and from the crop
# loaders, which decode each full-size image and are expected to bound every pass (assumed a few
# hundred crops/s with 8 workers). The CPU figures are measured on 2 cores (benchmarks/).
#   provenance     seconds (hashes the CSVs and the 88 MB checkpoint)
#   qualification  ~5 s, CPU only (planted problems at their default sizes; measured)
#   data           minutes, CPU only: every row validated, every image header read (estimate)
#   training       compute ~0.7 ms per crop (~45 s per epoch of 66,000 crops); loader-bound,
#                  estimate 2-6 min per such epoch, 1-3 h for 30 epochs, plus evaluating train
#                  and test once
#   embeddings     one forward over the test crops: compute ~10 s, loader-bound 2-5 min (estimate)
#   ksvd           torch on the GPU; on the CPU 2.3 min (237,360 tokens, 3 epochs; docs/paper-scale.md)
#   codes          forward over the test crops (as embeddings) + matching pursuit of 12.1 M tokens
#                  (torch on the GPU; on 2 loaded CPU cores ~22,800 tokens/s, 9 min: docs/paper-scale.md);
#                  codes.npz ~0.44 GB
#   content_style  seconds to a minute, CPU (bootstrap of the per-atom statistics; estimate)
#   reliance       seconds to a minute, CPU (bootstrap + 9999 permutations; estimate)
#   ablation       one more forward over the test crops + coding as in codes (estimate 3-6 min),
#                  30 + 30 single-atom removals as sparse head products (seconds)
#   concepts       the concept maps of the test crops read and resized once, then IoU per atom on the
#                  stored codes: CPU, estimate minutes (loader-bound like a forward pass)
#   gallery        seconds (the top patches of 8 atoms)
#   ooms           forward over 2 x 47,472 crops (BOGO + inverse; estimate 4-10 min loader-bound)
#                  and 14 constrained L1 fits on ~66,000 samples, CPU (benchmarks/analysis.py)
project:
  title: Certification evidence dossier - LARDv2, DINOv2-S
  model: DINOv2 ViT-S/14 + soft-argmax head (fine-tuned)
  dataset: LARDv2
run:
  seed: 0
  stages: [provenance, qualification, data, training, embeddings, ksvd, codes, content_style, reliance, ablation, concepts, gallery, ooms]
  device: auto          # cuda when available; mixed precision (bf16) on CUDA
  threads: 0
data:
  source: lard
  path: LARDv2          # dataset directory with metadata_*_{train,test}.csv (docs/method.md, Data)
  crop_size: 224
  patch: 14
  margin: 8
model:
  img_size: 224         # = data.crop_size (0 = follow the data stage)
  patch_size: 14
  pretrained: dinov2_vits14_pretrain.pth
  num_heads: 6
training:
  epochs: 30
  warmup_epochs: 5
  batch_size: 64
  lr: 5.0e-4
  backbone_lr_mult: null   # 0.1 because a pretrained backbone is given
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
