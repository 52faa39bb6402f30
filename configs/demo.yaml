# The embedded default: the demo dossier from generated data, on CPU (`make demo`).
project:
  title: Demo certification evidence dossier
  system: Vision-based landing aid - runway corner detector (demo)
  model: small ViT trained from scratch + soft-argmax head
  dataset: procedural LARDv2-format approaches, four visual domains
run:
  seed: 0
  stages: [provenance]
  device: cpu
