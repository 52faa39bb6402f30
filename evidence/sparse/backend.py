"""Which backend of the sparse engine runs: numpy + numba on the CPU, or torch (GPU, or forced).

Two backends compute the same codes (docs/paper-scale.md, "Sparse backends"):

* ``numpy``: numpy with the compiled numba kernels of :mod:`evidence.sparse._kernels`,
  GEMMs through torch's CPU BLAS. Matching pursuit and batch OMP, float32 and float64.
  The reference: every other backend is tested against it.
* ``torch``: :mod:`evidence.sparse.torch_engine`, matching pursuit (float32) and the
  K-SVD atom update as batched GEMMs on a torch device.

``backend="auto"`` picks torch when the device is a CUDA device and the work is float32
matching pursuit, numpy otherwise, so on the CPU the results stay those of the numpy
path bit for bit. ``backend="torch"`` with ``device="cpu"`` runs the torch path on the
CPU (what the tests compare against the numpy path).
"""

from __future__ import annotations

import re

import numpy as np

from ..validation import SparseInputError

BACKENDS = ("auto", "numpy", "torch")
_DEVICE = re.compile(r"^(cpu|cuda(:\d+)?)$")


def check_device(device: str) -> str:
    """A torch device name as given (``cpu``, ``cuda``, ``cuda:N``); anything else is refused.

    ``auto`` is resolved by :func:`evidence.devices.resolve_device` before it gets here.
    """
    dev = str(device).strip()
    if not _DEVICE.match(dev):
        raise SparseInputError(f"device: expected cpu, cuda or cuda:N (a resolved device), got {device!r}")
    return dev


def resolve_backend(backend: str, device: str = "cpu", method: str = "mp", dtype=np.float32) -> str:
    """``"numpy"`` or ``"torch"`` for a requested ``backend`` (one of :data:`BACKENDS`).

    ``device``: where torch runs; ``method``: "mp" or "omp"; ``dtype``: computation dtype.
    ``auto`` -> torch for float32 MP on a CUDA device, else numpy. An explicit ``torch``
    for OMP or float64 is refused (the torch backend implements float32 MP only).
    """
    if backend not in BACKENDS:
        raise SparseInputError(f"backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    dev = check_device(device)
    torch_ok = method == "mp" and np.dtype(dtype) == np.float32
    if backend == "auto":
        return "torch" if dev.startswith("cuda") and torch_ok else "numpy"
    if backend == "torch" and not torch_ok:
        raise SparseInputError(f"backend 'torch' implements float32 matching pursuit only; coder {method!r} "
                               f"with {np.dtype(dtype)} runs on backend 'numpy' (or 'auto')")
    return backend

