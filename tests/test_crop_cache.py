"""The epoch-0 crop cache: a second dataset of the same images gets the same bytes without decoding again.

The oracle is the render itself: with the cache cleared, every crop is rendered from the
decoded image; a kept crop must equal it byte for byte, a changed image file must be
rendered again, and crops of other epochs are never kept.
"""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest

from evidence.data import crop_cache
from evidence.data.dataset import RunwayCropDataset
from test_dataset import _corners, _make


@pytest.fixture
def samples(tmp_path):
    crop_cache.clear()
    yield _make(tmp_path, [("test", dom, "27", _corners(60, 50, 10, 30, 20), (120, 100))
                           for dom in ("xplane", "arcgis", "earth_studio", "bingmaps")])
    crop_cache.clear()


def _decodes(monkeypatch) -> list[str]:
    """Record every image decode the dataset does."""
    from evidence.data import dataset

    seen: list[str] = []
    real = dataset.read_image

    def counting(sample):
        seen.append(sample.sample_id)
        return real(sample)

    monkeypatch.setattr(dataset, "read_image", counting)
    return seen


def test_a_second_dataset_gets_the_kept_crops(samples, monkeypatch):
    seen = _decodes(monkeypatch)
    first = RunwayCropDataset(samples, "test", size=32, patch=8, margin=2, seed=3)
    rendered = [first.crop_uint8(i)[0] for i in range(len(first))]
    assert len(seen) == 4 and crop_cache.stats() == (4, 4 * 32 * 32 * 3)
    again = RunwayCropDataset(samples, "test", size=32, patch=8, margin=2, seed=3)
    kept = [again.crop_uint8(i)[0] for i in range(len(again))]
    assert len(seen) == 4  # no decode: every crop came from the cache
    assert all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(rendered, kept))
    kept[0][:] = 0  # a caller may change its copy; the kept crop stays
    assert np.array_equal(again.crop_uint8(0)[0], rendered[0])
    crop_cache.clear()
    fresh = [again.crop_uint8(i)[0] for i in range(len(again))]
    assert all(np.array_equal(a, b) for a, b in zip(rendered, fresh)) and len(seen) == 8


def test_another_crop_or_a_changed_image_is_rendered_again(samples, monkeypatch):
    seen = _decodes(monkeypatch)
    base = RunwayCropDataset(samples, "test", size=32, patch=8, margin=2, seed=3)
    base.crop_uint8(0)
    # another draw: a seed whose plan differs (the same plan is the same pixels, rightly kept)
    other = next(d for d in (RunwayCropDataset(samples, "test", size=32, patch=8, margin=2, seed=k)
                             for k in range(4, 200)) if d.plan(0) != base.plan(0))
    other.crop_uint8(0)
    RunwayCropDataset(samples, "test", size=32, patch=8, margin=2, seed=3, mode="inverse").crop_uint8(0)
    assert len(seen) == 3
    later = RunwayCropDataset(samples, "test", size=32, patch=8, margin=2, seed=3)
    later.set_epoch(1)  # a training epoch's crops are not kept
    later.crop_uint8(0)
    later.crop_uint8(0)
    assert len(seen) == 5 and crop_cache.stats()[0] == 3

    s = base.samples[0]  # the image file changes: its crop is rendered from the new pixels
    img = np.full((s.height, s.width, 3), 200, np.uint8)
    cv2.imwrite(str(s.image), img)
    st = os.stat(s.image)
    os.utime(s.image, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    crop, _ = base.crop_uint8(0)
    assert len(seen) == 6 and (crop[8:] == 200).all()


def test_the_cache_stops_keeping_at_its_bound(samples, monkeypatch):
    monkeypatch.setattr(crop_cache, "MAX_BYTES", 2 * 32 * 32 * 3)
    d = RunwayCropDataset(samples, "test", size=32, patch=8, margin=2, seed=3)
    for i in range(len(d)):
        d.crop_uint8(i)
    assert crop_cache.stats() == (2, 2 * 32 * 32 * 3)


def test_in_memory_images_are_not_kept(samples):
    from dataclasses import replace

    raw = [replace(s, image=open(s.image, "rb").read()) for s in samples.samples]
    d = RunwayCropDataset(raw, "test", size=32, patch=8, margin=2, seed=3)
    d.crop_uint8(0)
    assert crop_cache.stats() == (0, 0)


class _StatsAfterCrop(RunwayCropDataset):
    """Each item: the cache's count of crops right after rendering it (where the item was made)."""

    def __getitem__(self, index):
        self.crop_uint8(index)
        return crop_cache.stats()[0]


def test_a_dataloader_worker_keeps_nothing(samples):
    import torch

    d = _StatsAfterCrop(samples, "test", size=32, patch=8, margin=2, seed=3)
    in_worker = list(torch.utils.data.DataLoader(d, batch_size=None, num_workers=1))
    assert [int(n) for n in in_worker] == [0, 0, 0, 0]
    assert [d[i] for i in range(len(d))] == [1, 2, 3, 4]  # the main process keeps them


class _DecodedInWorker(RunwayCropDataset):
    """Each item: its crop, and whether rendering it decoded the image (in the process that made the item)."""

    def __getitem__(self, index):
        from evidence.data import dataset

        seen = []
        real = dataset.read_image
        dataset.read_image = lambda s: seen.append(s) or real(s)
        try:
            crop, _ = self.crop_uint8(index)
        finally:
            dataset.read_image = real
        return crop, bool(seen)


def test_a_dataloader_worker_reads_the_crops_kept_before_its_fork(samples):
    import torch

    d = _DecodedInWorker(samples, "test", size=32, patch=8, margin=2, seed=3)
    kept = [d[i][0] for i in range(2)]  # kept in the main process, before the worker starts
    got = list(torch.utils.data.DataLoader(d, batch_size=None, num_workers=1))
    assert [bool(decoded) for _, decoded in got] == [False, False, True, True]
    assert all(np.array_equal(np.asarray(c), k) for (c, _), k in zip(got, kept))
