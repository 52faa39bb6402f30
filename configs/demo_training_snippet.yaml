# Recommended `data` crop settings and `model` / `training` sections for configs/demo.yaml
# (tested with `evidence train`; see the training helper's report for measured numbers).
# The crops are made by the data stage: model.img_size / patch_size 0 follow data.crop_size / patch.
run:
  seed: 0
  stages: [data, training]
  device: cpu
  threads: 1            # 1 compute thread + 1 DataLoader worker uses 2 cores without OpenMP barrier stalls
data:
  source: synth
  images_per_domain: 200  # 560 train / 120 test crops
  synth_size: [256, 256]  # PNG decode dominates the epoch at 512 px
  crop_size: 64
  patch: 8
  margin: 8
model:
  img_size: 0           # = data.crop_size (64)
  patch_size: 0         # = data.patch (8) -> 8 x 8 = 64 patch tokens
  embed_dim: 96
  depth: 4
  num_heads: 3
  mlp_ratio: 4.0
  layerscale_init: 1.0
  pretrained: ""
training:
  epochs: 40
  warmup_epochs: 2
  batch_size: 16
  lr: 2.0e-3
  backbone_lr_mult: null  # 1.0 (scratch)
  weight_decay: 1.0e-4
  huber_delta_px: 8
  grad_clip: 1.0
  amp: true               # CUDA only; ignored on CPU
  num_workers: 1
  eval_batch_size: 64
  curve_eval_samples: 64
  eval_train_max: 0
  checkpoint: ""
