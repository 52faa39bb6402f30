"""codes.npz / atom_stats.npz: round trip, and every malformed file is an ArtifactError naming the file."""

from __future__ import annotations

import dataclasses
import zipfile

import numpy as np
import pytest

from evidence.artifacts.codes import (CODES_FILE, STATS_FILE, AtomStats, Codes, read_atom_stats, read_codes,
                                      write_atom_stats, write_codes)
from evidence.artifacts.npzio import write_npz
from evidence.errors import ArtifactError


def make_codes(K=10, k=3, G=4, seed=0) -> Codes:
    """Three images (two test, one val), every non-cue patch of each coded."""
    rng = np.random.default_rng(seed)
    n_img, per = 3, G * G - 1
    n = n_img * per
    return Codes(idx=rng.integers(0, K, (n, k)), val=rng.normal(size=(n, k)).astype(np.float32),
                 image=np.repeat(np.arange(n_img), per), patch=np.tile(np.arange(1, G * G), n_img),
                 row_ids=np.array(["r0", "r1", "r2"]), image_split=np.array([0, 0, 1]),
                 image_domain=np.array([0, 1, 1]), splits=np.array(["test", "val"]),
                 domains=np.array(["day", "night"]), n_atoms=K, grid=G)


def make_stats(K=10, t=2) -> AtomStats:
    top_val = np.full((K, t), np.nan, np.float32)
    top_image = np.full((K, t), -1)
    top_patch = np.full((K, t), -1)
    top_val[0] = [2.0, 1.0]
    top_image[0] = [2, 2]
    top_patch[0] = [5, 3]
    counts = np.zeros((K, 2), np.int64)
    counts[0] = [4, 7]
    return AtomStats(stats_split="test", counts=counts, abs_sums=counts * 0.5, n_tokens=np.array([15, 15]),
                     n_images=np.array([1, 1]), topk_split="val", top_val=top_val, top_image=top_image,
                     top_patch=top_patch, domains=np.array(["day", "night"]))


def test_codes_round_trip_and_helpers(tmp_path):
    c = make_codes()
    write_codes(tmp_path, c)
    r = read_codes(tmp_path)
    assert r.idx.dtype == np.uint16 and r.val.dtype == np.float32
    assert r.image.dtype == np.int32 and r.patch.dtype == np.int16 and r.image_split.dtype == np.int8
    for f in dataclasses.fields(Codes):
        np.testing.assert_array_equal(getattr(r, f.name), getattr(c, f.name))
    assert (r.n_atoms, r.grid, r.k, r.n_tokens, r.n_images) == (10, 4, 3, 45, 3)
    np.testing.assert_array_equal(r.image_mask("val"), [False, False, True])
    np.testing.assert_array_equal(np.flatnonzero(r.for_split("test")), np.arange(30))
    np.testing.assert_array_equal(r.token_domain(), np.repeat([0, 1, 1], 15))
    dense = r.dense(r.for_split("val"))
    assert dense.shape == (15, 10)
    np.testing.assert_allclose(dense.sum(1), c.val[30:].sum(1), rtol=1e-5, atol=1e-6)
    with pytest.raises(ArtifactError, match="'train' was not coded"):
        r.for_split("train")
    # same arrays -> same bytes
    write_codes(tmp_path / "again.npz", c)
    assert (tmp_path / CODES_FILE).read_bytes() == (tmp_path / "again.npz").read_bytes()


def test_codes_float16_values_kept(tmp_path):
    c = dataclasses.replace(make_codes(), val=make_codes().val.astype(np.float16))
    assert read_codes(write_codes(tmp_path, c)).val.dtype == np.float16


def test_stats_round_trip_and_helpers(tmp_path):
    s = make_stats()
    write_atom_stats(tmp_path, s)
    r = read_atom_stats(tmp_path)
    assert (r.stats_split, r.topk_split, r.n_atoms, r.n_viz) == ("test", "val", 10, 2)
    for f in dataclasses.fields(AtomStats):
        np.testing.assert_array_equal(getattr(r, f.name), getattr(s, f.name))
    np.testing.assert_allclose(r.rates()[0], [4 / 15, 7 / 15])
    np.testing.assert_allclose(r.mean_abs()[0], (2 + 3.5) / 30)
    assert r.top_image.dtype == np.int32 and r.top_patch.dtype == np.int16


def test_truncated_files(tmp_path):
    p = write_codes(tmp_path, make_codes())
    q = write_atom_stats(tmp_path, make_stats())
    for path, reader in ((p, read_codes), (q, read_atom_stats)):
        path.write_bytes(path.read_bytes()[:200])
        with pytest.raises(ArtifactError, match=rf"{path.name}.*truncated or corrupt"):
            reader(tmp_path)


def test_missing_file_names_the_stage(tmp_path):
    with pytest.raises(ArtifactError, match=r"codes\.npz.*did the codes stage run"):
        read_codes(tmp_path)
    with pytest.raises(ArtifactError, match=r"atom_stats\.npz.*did the codes stage run"):
        read_atom_stats(tmp_path)


def _rewrite(path, **changes):
    with np.load(path) as f:
        data = {k: f[k] for k in f.files}
    for k, v in changes.items():
        if v is None:
            del data[k]
        else:
            data[k] = v
    write_npz(path, data)


def test_missing_key(tmp_path):
    p = write_codes(tmp_path, make_codes())
    _rewrite(p, patch=None)
    with pytest.raises(ArtifactError, match=r"codes\.npz.*missing array\(s\) patch"):
        read_codes(tmp_path)
    q = write_atom_stats(tmp_path, make_stats())
    _rewrite(q, top_val=None)
    with pytest.raises(ArtifactError, match=r"atom_stats\.npz.*missing array\(s\) top_val"):
        read_atom_stats(tmp_path)


@pytest.mark.parametrize("key, value, message", [
    ("val", np.zeros((45, 2), np.float32), r"val: expected shape \[45, 3\]"),
    ("image", np.zeros(44, np.int32), r"image: expected shape \[45\]"),
    ("image_domain", np.zeros(2, np.int16), r"image_domain: expected shape \[3\]"),
    ("idx", np.full((45, 3), 10, np.uint16), r"idx: expected indices in \[0, 10\)"),
    ("val", np.full((45, 3), np.nan, np.float32), r"val: 135 non-finite"),
    ("image_split", np.array([0, 0, 2], np.int8), r"image_split: expected indices in \[0, 2\)"),
    ("patch", np.full(45, 16, np.int16), r"patch: expected indices in \[0, 16\)"),
    ("splits", np.array(["test", "test"]), "splits: expected distinct"),
])
def test_codes_wrong_arrays(tmp_path, key, value, message):
    p = write_codes(tmp_path, make_codes())
    _rewrite(p, **{key: value})
    with pytest.raises(ArtifactError, match=rf"{CODES_FILE}: {message}"):
        read_codes(tmp_path)


def test_cue_patch_refused_by_reader_and_writer(tmp_path):
    c = make_codes()
    patch = c.patch.copy()
    patch[7] = 0
    with pytest.raises(ArtifactError, match=r"codes\.npz: patch: the cue patch 0 must not be coded.*row 7"):
        write_codes(tmp_path, dataclasses.replace(c, patch=patch))
    assert not (tmp_path / CODES_FILE).exists()
    p = write_codes(tmp_path, c)
    _rewrite(p, patch=patch.astype(np.int16))
    with pytest.raises(ArtifactError, match=r"codes\.npz: patch: the cue patch 0"):
        read_codes(tmp_path)
    s = make_stats()
    tp = s.top_patch.copy()
    tp[0, 1] = 0
    with pytest.raises(ArtifactError, match=r"atom_stats\.npz: top_patch: the cue patch 0.*atom 0, entry 1"):
        write_atom_stats(tmp_path, dataclasses.replace(s, top_patch=tp))


@pytest.mark.parametrize("key, value, message", [
    ("counts", np.zeros((10, 3), np.int64), r"counts: expected shape \[\*, 2\]"),
    ("abs_sums", np.zeros((9, 2)), r"abs_sums: expected shape \[10, 2\]"),
    ("counts", np.full((10, 2), 16, np.int64), "counts: atom 0 is active on 16 tokens of domain 'day'"),
    ("top_image", np.full((10, 2), -1, np.int32), "top_image / top_patch: expected -1 in both exactly"),
    ("top_val", np.zeros((10, 2), np.float32), r"top_val: expected finite values.*\(atom 1, entry 0\)"),
    ("stats_split", np.array(["test"]), r"stats_split: expected shape \[\]"),
    ("n_tokens", np.array([15.0, 15.0]), "n_tokens: expected dtype"),
])
def test_stats_wrong_arrays(tmp_path, key, value, message):
    q = write_atom_stats(tmp_path, make_stats())
    _rewrite(q, **{key: value})
    with pytest.raises(ArtifactError, match=rf"{STATS_FILE}: {message}"):
        read_atom_stats(tmp_path)


def test_not_a_zip(tmp_path):
    (tmp_path / CODES_FILE).write_text("not a zip")
    with pytest.raises(ArtifactError, match="truncated or corrupt"):
        read_codes(tmp_path)
    assert not zipfile.is_zipfile(tmp_path / CODES_FILE)
