"""Generator output read back by the loader: identical corners, splits, domains, sizes."""

from __future__ import annotations

import numpy as np
import pytest

from evidence.data import synth

from evidence.cli.data import run_check
from evidence.data.lard_reader import load_lard


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "ds"
    summary = synth.generate_dataset(out, images_per_domain=3, seed=11, size=(96, 64))
    return out, summary


def test_loader_reads_generator_output_with_identical_corners(generated):
    out, summary = generated
    ds = load_lard(out, verify="decode")
    assert len(ds.samples) == 12 and ds.splits == ["train", "val", "test"]
    assert {s.domain for s in ds.samples} == {"xplane", "ges", "arcgis", "bingmaps"}
    assert all((s.width, s.height) == (96, 64) for s in ds.samples)
    by_uuid = {s.meta["uuid"]: s for s in ds.samples}
    specs, _ = synth.plan_dataset(3, 11, (96, 64))
    checked = 0
    for spec in specs:
        if spec.split != "test":  # re-rendering costs time; one split is enough
            continue
        scene = synth.render_item(spec)
        s = by_uuid[synth.item_uuid(spec)]
        assert (s.split, s.domain, s.airport) == (spec.split, spec.domain, spec.airport)
        assert [r.designator for r in s.runways] == [r["runway"] for r in scene.rows]
        for rw, row in zip(s.runways, scene.rows):
            # the CSV carries 3 decimals; the loader must return exactly those values
            np.testing.assert_array_equal(rw.corners, np.round(np.asarray(row["corners"], np.float64), 3))
            np.testing.assert_allclose(rw.corners, row["corners"], atol=5e-4 + 1e-9)
        checked += 1
    assert checked == 4


def test_generated_dataset_passes_check(generated, capsys):
    out, _ = generated
    assert run_check(out) == 0
    assert "12 images" in capsys.readouterr().out
