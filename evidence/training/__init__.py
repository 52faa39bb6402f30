"""Training and evaluation of the keypoint model (docs/method.md, Training and accuracy metrics).

* :mod:`.loop` - ``fit`` (AdamW, warmup + cosine, grad clipping, AMP on CUDA, resumable
  checkpoints), ``predict``;
* :mod:`.losses` - Huber loss on visible keypoints;
* :mod:`.schedule` - learning-rate factor per step;
* :mod:`.metrics` - MAE / median px, percentiles, per-domain, mean-predictor baseline (numpy);
* :mod:`.evaluate` - both splits + baseline in one call;
* :mod:`.synthetic` - planted-truth quadrilaterals for tests and benchmarks;
* :mod:`.cli` - ``evidence train CONFIG``.
"""
