"""Dependence groups of dataset rows (evidence.data.groups)."""

from types import SimpleNamespace

import pytest

from evidence.data.groups import dependence_groups


def _row(i, domain, scenario, cam, split="test"):
    meta = {"lat_cam": cam[0], "lon_cam": cam[1], "alt_cam": cam[2]} if cam else {}
    return SimpleNamespace(sample_id=f"{domain}:{i}", split=split, scenario=scenario, domain=domain, meta=meta)


def test_pose_groups_the_renderings_of_one_camera_pose():
    rows = [_row(i, d, "KXYZ_09_3", cam) for i, cam in enumerate([("1.0", "2.0", "300"), ("1.1", "2.0", "280")])
            for d in ("xplane", "ges", "arcgis", "bingmaps")]
    pose = dependence_groups(rows, "pose")
    assert len(set(pose)) == 2 and len(set(pose[:4])) == 1 and pose[0] != pose[4]
    assert len(set(dependence_groups(rows, "scenario"))) == 1  # one approach sequence
    assert len(set(dependence_groups(rows, "row"))) == 8


def test_rows_without_a_camera_stand_alone_and_splits_never_merge():
    rows = [_row(0, "real", "S1", None), _row(1, "real", "S1", None), _row(2, "real", "S1", None, split="train")]
    assert len(set(dependence_groups(rows, "pose"))) == 3
    assert len(set(dependence_groups(rows, "scenario"))) == 2
    with pytest.raises(ValueError, match="group_by"):
        dependence_groups(rows, "airport")
