# Paper-scale scratch variant (GPU): the same ViT-S/14 layout, randomly initialised, 60 epochs.
# Compare with configs/lardv2_dinov2s.yaml (pretrained, 30 epochs); paper Table I:
# pretrained 4.4 / 1.9 px, scratch 7.4 / 3.2 px (test MAE / median).
project:
  title: Certification evidence dossier - LARDv2, ViT-S/14 from scratch
  model: ViT-S/14 (DINOv2 layout, random init) + soft-argmax head
  dataset: LARDv2
run:
  seed: 0
  stages: [provenance, data, training]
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
