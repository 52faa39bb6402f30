# Rehearsal of the paper-scale pipeline on 2 CPU cores: configs/lardv2_dinov2s.yaml's stages and
# model at a size that runs in minutes. It proves the path end to end (generated data in the LARDv2
# format read back through data.source: lard, a checkpoint in the official DINOv2 ViT-S/14 layout
# read through model.pretrained, 224 px crops, 14 px patches, 256 patch tokens, d = 384, K = 512);
# it cannot give the paper's accuracy or its analyses' figures, which need the real weights and
# LARDv2. Its weights are random and it trains one epoch on 112 crops.
#
#   evidence data synth --out runs/paper-rehearsal/lardv2 --images-per-domain 40 \
#       --images-per-split test=16 --seed 0 --size 512x512
#   evidence model init-dinov2 --arch vits14 --out runs/paper-rehearsal/dinov2_vits14_random.pth
#   evidence run configs/paper_rehearsal.yaml --out runs/paper-rehearsal/run
#
# Paths below are relative to this file. Departures from the paper configs, each for the size only:
# 200 generated images (train 28, val 6, test 16 per domain), 1 epoch, and a dictionary pool of 16
# patches per test image (64 x 17 = 1088 tokens, more than K; the paper pools 4 per image of 47,472).
# Measured (one run, 2 shared cores, niced): the figures at the end of this file.
project:
  title: Certification evidence dossier - paper-scale rehearsal (random DINOv2-layout weights, generated data)
  model: DINOv2 ViT-S/14 layout, RANDOM weights (evidence model init-dinov2) + soft-argmax head
  dataset: procedural LARDv2-format approaches (evidence data synth), read as LARDv2
run:
  seed: 0
  stages: [provenance, qualification, data, training, embeddings, ksvd, codes, content_style, reliance, ablation, concepts, gallery, ooms]
  device: cpu
  threads: 0
data:
  source: lard            # the real-data path: the generator's files are read as a LARDv2 dataset
  path: ../runs/paper-rehearsal/lardv2
  crop_size: 224
  patch: 14
  margin: 8
model:
  img_size: 224
  patch_size: 14
  pretrained: ../runs/paper-rehearsal/dinov2_vits14_random.pth
  num_heads: 6
training:
  epochs: 1
  warmup_epochs: 0
  batch_size: 16
  lr: 5.0e-4
  backbone_lr_mult: null   # 0.1: a backbone file is given (its weights happen to be random)
  weight_decay: 1.0e-4
  huber_delta_px: 8
  grad_clip: 1.0
  num_workers: 1
  eval_batch_size: 32
  curve_eval_samples: 16
embeddings:
  splits: [test]
  pool_patches: 16        # 64 test images x (CLS + 16) = 1088 tokens > K = 512 (paper: 4 per image)
  batch_size: 32
ksvd:
  n_atoms: 512
  nnz: 8
  batch_size: 8192
  epochs: 3
codes:
  splits: [test]
  stats_split: test
  gallery_split: test
  n_viz: 4
  batch_size: 32
content_style:
  n_bootstrap: 200
  # the generator renders each camera pose in all four domains: resample poses (configs/demo.yaml)
  resample: pose
reliance:
  n_bootstrap: 200
  resample: pose
ablation:
  split: test
  batch_size: 32
  n_causal_atoms: 30
  n_bootstrap: 200
  resample: pose
concepts:
  # atoms' concept labels on the codes of the test split (label-derived concept maps for real
  # LARDv2, the generator's maps for generated data); CPU, the codes already stored
  n_bootstrap: 200
  resample: pose
gallery:
  top_n: 4
  n_patches: 4
ooms:
  split: test
  lambdas: [0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000]
  # the paper's strength per training sample (300 / 66,460.8; docs/method.md, OOMS monitor)
  lambda_ref_per_sample: 0.0045139
  group_by: pose
  bootstrap: 1000
  batch_size: 32
# Measured once (2026-12-25, `nice /usr/bin/time -v evidence run`, 2 shared cores, the 12 stages
# before concepts was added, PDF included): 15 min 14 s wall at a load average of 6-9 (other jobs
# and tests ran beside it), 348 s CPU (user + sys; about 3-4 min on 2 idle cores, an estimate),
# peak RSS 3.0 GB. Stages: training 467 s (one epoch, 112 crops, plus evaluating 112 + 64),
# codes 111 s, ooms 95 s, ablation 86 s, embeddings 41 s, qualification 21 s, gallery 15 s,
# reliance 13 s, data 11 s, content_style 8 s, ksvd 5 s, provenance 0.2 s. Data generation
# (`evidence data synth`, 200 images at 512 px) 25 s; `evidence model init-dinov2` 4 s.
