# The multi-seed demo (`make demo-seeds`): configs/demo.yaml made smaller (fewer images
# and epochs) so that three retraining seeds and their aggregate take minutes on 2 cores:
#   evidence run configs/demo_seeds.yaml --seeds 0 1 2 --out runs/demo-seeds
# The data stage is generated once and shared by the seeds; everything from training on
# is redone per seed. Numbers are weaker than the one-seed demo's: it shows the mechanics
# (spread across seeds, atom stability, the aggregate dossier), not the model.
project:
  title: Demo certification evidence dossier (three retraining seeds)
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
  images_per_domain: 160  # all splits, separated by airport (two thirds of the one-seed demo)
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
  epochs: 20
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
ablation:
  # item ablation.atoms: the 30 most relied-on atoms and 30 random other classed atoms, each removed
  # and scrubbed; about two extra readouts of the head over the split (measured: see docs/method.md 13)
  n_causal_atoms: 30
  n_bootstrap: 200        # per-atom intervals; one matrix product per atom set
ooms:
  split: test             # 144 rows -> 288 crops (BOGO + inverse), ~200 to fit and ~86 to evaluate
  lambdas: [0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000]
  # The reference penalty keeps the paper's strength per training sample. The paper's lambda = 300 is in
  # the summed convention: BCE summed over its training samples, which are 70% of its 47,472 test images,
  # each giving a BOGO and an inverse-BOGO crop: 0.7 x 2 x 47,472 = 66,460.8 (~66,461) samples, so
  # 300 / 66,460.8 = 0.0045139 per sample; on the ~200 training samples here about 0.9 summed.
  # (lambda_ref = 300 summed would be 1.5 per sample here, over 300 times the paper's strength: no atom.)
  lambda_ref_per_sample: 0.0045139
  bootstrap: 1000
  knn_k: 5
