"""Orchestration: the stages of a run, their cache keys (code digests), the run lock
and the provenance record."""
