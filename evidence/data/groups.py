"""Which dataset rows are not independent of each other (for splits and bootstraps).

Rows that share an approach are correlated: the frames of one approach sequence in real
LARD data (its ``scenario``), or, in the procedural data, one camera pose rendered in
every visual domain (same ``scenario`` and the same camera position). Resampling or
splitting rows one by one would treat them as independent evidence.
"""

from __future__ import annotations

from typing import Iterable, Literal

import numpy as np

from .lard import Sample

GroupBy = Literal["scenario", "pose", "row"]
#: CSV columns that place the camera (LARDv2): equal for the renderings of one pose
_CAMERA = ("lat_cam", "lon_cam", "alt_cam")


def dependence_key(sample: Sample, group_by: str) -> str:
    """The group key of one row: its split and scenario, its camera pose, or the row itself."""
    if group_by == "scenario":
        return f"{sample.split}|{sample.scenario}"
    if group_by == "pose":
        m = sample.meta
        if all(m.get(c) for c in _CAMERA):
            return "|".join([sample.split, sample.scenario] + [str(m[c]) for c in _CAMERA])
        return f"{sample.split}|{sample.sample_id}"  # no camera recorded: the row stands alone
    if group_by == "row":
        return sample.sample_id
    raise ValueError(f"group_by: expected scenario, pose or row, got {group_by!r}")


def dependence_groups(samples: Iterable[Sample], group_by: str) -> np.ndarray:
    """Group id [n] (int32, 0..G-1 in key order) of every sample."""
    keys = np.array([dependence_key(s, group_by) for s in samples])
    _, gid = np.unique(keys, return_inverse=True)
    return gid.astype(np.int32)
