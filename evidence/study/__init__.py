"""Studies across runs: the aggregate of retraining seeds and the diff of two bundles."""
