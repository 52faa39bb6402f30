"""The epoch-0 crops of one process, kept once rendered: the analysis stages see the same crops.

Every stage after training reads the same crops of the test split: the BOGO draw of epoch
0, which the training stage evaluates and the embeddings, codes, ablation and ooms stages
forward again, each through its own :class:`~evidence.data.dataset.RunwayCropDataset`.
Decoding a 256 px PNG and resizing it costs about 1.6 ms; a rendered 64 px crop is 12 KiB.
So :meth:`RunwayCropDataset.crop_uint8` keeps the epoch-0 crops it renders here, keyed by
everything that decides their pixels (the image file's path, inode, size, modification and
change times, the runway's corners, the crop plan, the cue and the patch size), and a later stage of
the same run gets the same bytes without decoding again.

Only epoch-0 crops rendered in the main process are kept: a training epoch's random crops
past epoch 0 are not asked for twice, and a DataLoader worker (a forked copy) would only
hold its own share until it exits. The cache holds at most :data:`MAX_BYTES`, first come
first kept (a stage reads its split in one pass, which an LRU would evict before the next
stage asks); past that, crops are rendered and not kept. In-memory images (bytes) are not
kept. A replaced image file is a new key (a new inode, size or modification or change
time); the one case the key cannot see is a file rewritten in place, at the same size,
within one tick of the file system's clock of the earlier read, which no stage does.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np

#: the cache's bound: 512 MiB holds 43,000 crops of 64 px or 3,500 of 224 px
MAX_BYTES = 512 * 2**20

_lock = threading.Lock()
_crops: dict[tuple, np.ndarray] = {}
_nbytes = 0


def crop_key(image: Path | bytes, corners: np.ndarray, plan, cue: str, patch: int) -> tuple | None:
    """The key of one rendered crop, or None when it is not to be kept (an in-memory image, a missing file).

    ``plan`` is a frozen :class:`~evidence.data.crops.CropPlan` (hashable).
    """
    if isinstance(image, (bytes, bytearray)):
        return None
    try:
        st = os.stat(image)
    except OSError:
        return None  # the render raises the error that names the image
    # a file replaced by a rename has a new inode; one rewritten in place, a new size or change time
    return (os.fspath(image), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns,
            np.asarray(corners, np.float64).tobytes(), plan, str(cue), int(patch))


def in_main_process() -> bool:
    """Whether this is not a DataLoader worker (whose additions would die with it)."""
    try:
        from torch.utils.data import get_worker_info
    except ImportError:  # pragma: no cover
        return True
    return get_worker_info() is None


def get(key: tuple | None) -> np.ndarray | None:
    """A copy of the crop kept under ``key`` (the caller may change it), or None."""
    if key is None:
        return None
    with _lock:
        crop = _crops.get(key)
    return None if crop is None else crop.copy()


def put(key: tuple | None, crop: np.ndarray) -> None:
    """Keep a copy of ``crop`` under ``key`` while the cache is below :data:`MAX_BYTES`."""
    global _nbytes
    if key is None:
        return
    with _lock:
        if key in _crops or _nbytes + crop.nbytes > MAX_BYTES:
            return
        kept = np.array(crop, copy=True)
        kept.setflags(write=False)
        _crops[key] = kept
        _nbytes += kept.nbytes


def clear() -> None:
    """Forget every kept crop."""
    global _nbytes
    with _lock:
        _crops.clear()
        _nbytes = 0


def stats() -> tuple[int, int]:
    """(crops kept, bytes kept)."""
    with _lock:
        return len(_crops), _nbytes
