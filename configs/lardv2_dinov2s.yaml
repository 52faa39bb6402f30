# Paper-scale setup (GPU): DINOv2 ViT-S/14 backbone from a LOCAL file, 224 px crops, 30 epochs.
#
# Nothing is downloaded. Put the official checkpoint next to this file (or give an absolute
# path), e.g. dinov2_vits14_pretrain.pth from facebookresearch/dinov2 (ViT-S/14, 22.06 M
# parameters; the *_reg4 variant with 4 register tokens works too). The architecture is read
# from its keys; the backbone learning rate is 0.1 x lr (training.backbone_lr_mult: null).
# The scratch variant of Table I is configs/lardv2_scratch.yaml.
project:
  title: Certification evidence dossier - LARDv2, DINOv2-S
  model: DINOv2 ViT-S/14 + soft-argmax head (fine-tuned)
  dataset: LARDv2
run:
  seed: 0
  stages: [provenance, data, training]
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
