"""The torch backend of the sparse engine: matching pursuit and K-SVD's atom update as batched GEMMs.

Pure numerics: numpy arrays in, numpy arrays out; the work runs on a torch device
(``"cpu"``, ``"cuda"``, ``"cuda:N"``). Conventions are those of
:mod:`evidence.sparse.coding` (samples are rows, ``D`` is ``[d, K]`` with unit
columns, codes are ``(indices [n, k] int64, values [n, k] float32)``).

Matching pursuit (:class:`TorchCoder`): the correlations ``C = Z @ D`` are one GEMM per
chunk of ``chunk_size`` rows counted from the first row, exactly as the numpy path
chunks them, and the ``k`` steps then run on a whole block of rows at once:
``j = argmax |c|`` (first index on ties, as ``numpy.argmax``), ``v = c_j``, and
``c <- c - v G[j]`` formed as the product ``v G[j]`` and then the subtraction (two
roundings, as the numba kernel does). On the CPU the two paths therefore give the same
bits (``tests/test_sparse_torch.py`` checks it); on a GPU the GEMM sums in another
order, so a correlation differs by about ``d * eps * ||z||`` (``~2e-5 ||z||`` at
d = 384 in float32) and a code differs only where two atoms' correlations are that
close. Only float32 MP is offered here; OMP and float64 inputs stay on the numpy path.

K-SVD's atom update (:func:`atom_update`): with the dense batch codes ``X`` [m, K]
(scattered from the sparse codes) the residual ``R = Z - X D^T`` and
``U = R^T X + D diag(||x_j||^2)`` are two GEMMs; forming ``R`` first keeps float32
accurate even when the data has a large mean (the numpy path instead sums
``Z^T X - D (X^T X - diag)`` in float64 on the CPU, where float64 is cheap; on a GPU
float64 GEMMs are slow, 1/64 of the float32 rate on most 24 GB cards).
"""

from __future__ import annotations

import numpy as np

from ._merge import merge_duplicates

#: rows per correlation GEMM by default: the same as :data:`evidence.sparse.coding.DEFAULT_CHUNK`
#: (not imported: coding imports this module to build its coders; a test checks they agree)
DEFAULT_CHUNK = 1024

#: rows whose k MP steps run together on a GPU: C and one gathered G block of
#: 65,536 x K float32 are 128 MB each at K = 512
CUDA_BLOCK_ROWS = 65_536
#: the same on the CPU (torch forced there for testing): the numpy path's block size
CPU_BLOCK_ROWS = 8_192


def _torch():
    import torch

    return torch


def _no_tf32(torch, device) -> None:
    """Refuse to run float32 GEMMs in TF32 (10-bit mantissa): codes would differ from the CPU's."""
    if device.type == "cuda" and torch.backends.cuda.matmul.allow_tf32:
        raise RuntimeError("torch.backends.cuda.matmul.allow_tf32 is set: the sparse engine needs full "
                           "float32 products; set it to False (or torch.set_float32_matmul_precision('highest'))")


class TorchCoder:
    """A dictionary prepared for repeated matching-pursuit encoding on a torch device.

    ``D`` [d, K] float32 unit columns, ``k`` steps, ``device`` a torch device name. The
    Gram matrix ``G = D^T D`` [K, K] is computed once, on the device. Interface of
    :class:`evidence.sparse.coding._Coder`: attributes ``D`` (numpy [d, K]), ``K``,
    ``k``, ``method``, ``dtype``, and :meth:`encode`.
    """

    def __init__(self, D: np.ndarray, k: int, device: str = "cpu", block_rows: int | None = None) -> None:
        torch = _torch()
        self.dtype = np.dtype(np.float32)
        self.D = np.ascontiguousarray(D, dtype=np.float32)  # [d, K]
        self.d, self.K = self.D.shape
        self.k = int(k)
        self.method = "mp"
        self.device = torch.device(device)
        _no_tf32(torch, self.device)
        self.block_rows = int(block_rows or (CUDA_BLOCK_ROWS if self.device.type == "cuda" else CPU_BLOCK_ROWS))
        self.Dt = torch.from_numpy(self.D).to(self.device)
        # the numpy path's Gram is torch's D^T @ D too (evidence.sparse._parallel.matmul)
        self.G = (self.Dt.T @ self.Dt).contiguous()  # [K, K]

    def encode(self, Z: np.ndarray, chunk_size: int = DEFAULT_CHUNK, *, energy: bool = False):
        """Codes of every row of ``Z`` [n, d] -> (indices [n, k] int64, values [n, k] float32).

        With ``energy=True`` also the squared norm of each row's projection on its code,
        [n] float64 (``sum_t c_t^2``, as :meth:`evidence.sparse.coding._Coder.encode`).
        """
        torch = _torch()
        n = Z.shape[0]
        idx = np.empty((n, self.k), dtype=np.int64)
        val = np.empty((n, self.k), dtype=np.float32)
        en = np.empty(n, dtype=np.float64) if energy else None
        per = max(1, self.block_rows // chunk_size) * chunk_size
        with torch.inference_mode():
            for s in range(0, n, per):
                e = min(n, s + per)
                Zb = torch.from_numpy(np.ascontiguousarray(Z[s:e], dtype=np.float32))
                if self.device.type == "cuda":
                    Zb = Zb.pin_memory().to(self.device, non_blocking=True)
                C = torch.empty((e - s, self.K), dtype=torch.float32, device=self.device)
                for a in range(0, e - s, chunk_size):
                    b = min(e - s, a + chunk_size)
                    # one GEMM per chunk, as the numpy path: the same blocking, the same bits on the CPU
                    torch.matmul(Zb[a:b], self.Dt, out=C[a:b])
                i_t, v_t = self._steps(C)
                i_np = i_t.cpu().numpy()
                v_np = v_t.cpu().numpy()
                if en is not None:
                    en[s:e] = np.einsum("ij,ij->i", v_np, v_np, dtype=np.float64)
                idx[s:e], val[s:e] = merge_duplicates(i_np, v_np, self.K)
        return (idx, val, en) if energy else (idx, val)

    def _steps(self, C):
        """k MP steps on correlations ``C`` [m, K] (overwritten) -> (idx [m, k], val [m, k]) tensors."""
        torch = _torch()
        m = C.shape[0]
        idx = torch.empty((m, self.k), dtype=torch.int64, device=C.device)
        val = torch.empty((m, self.k), dtype=torch.float32, device=C.device)
        upd = torch.empty_like(C)
        for t in range(self.k):
            j = C.abs().argmax(dim=1)  # first maximal index on ties, as numpy.argmax
            v = C.gather(1, j[:, None])  # [m, 1]
            idx[:, t] = j
            val[:, t] = v[:, 0]
            if t + 1 < self.k:  # the last step's correlations are never read
                # c -= v G[j]: the product rounded, then the subtraction (no fused multiply-add),
                # as the numba kernel and the numpy steps compute it
                torch.index_select(self.G, 0, j, out=upd)
                upd.mul_(v)
                C.sub_(upd)
        return idx, val


def atom_update(Z: np.ndarray, idx: np.ndarray, val: np.ndarray, D: np.ndarray, used: np.ndarray,
                device: str = "cpu", codes: bool = False):
    """One Jacobi K-SVD step of every atom on a batch, as batched GEMMs on ``device``.

    Z [m, d] float32 batch; idx/val [m, k] its codes (distinct atoms per row, value 0 =
    padding); D [d, K] float32 the dictionary that coded it; used [K] bool, atoms some
    sample of the batch uses. For every atom ``j``, ``u_j = E_j x_j = R^T x_j + d_j
    ||x_j||^2`` with ``R = Z - X D^T`` and ``d_j <- u_j / ||u_j||`` where ``j`` is used and
    ``u_j != 0``, else the old ``d_j``. Returns ``(D_new [d, K] float32, values [m, k]
    float32 or None)``: with ``codes=True`` the updated coefficients
    ``x_{j,w} <- E_j^T d_j_new = R d_j_new + x_{j,w} (d_j . d_j_new)`` at the non-zero
    entries (zeros stay zero). ``D_new`` is not re-normalised, as in the numpy path.
    """
    torch = _torch()
    dev = torch.device(device)
    _no_tf32(torch, dev)
    m, d = Z.shape
    K = D.shape[1]
    with torch.inference_mode():
        Zt = torch.from_numpy(np.ascontiguousarray(Z, dtype=np.float32)).to(dev)
        Dt = torch.from_numpy(np.ascontiguousarray(D, dtype=np.float32)).to(dev)
        it = torch.from_numpy(np.ascontiguousarray(idx, dtype=np.int64)).to(dev)
        vt = torch.from_numpy(np.ascontiguousarray(val, dtype=np.float32)).to(dev)
        X = torch.zeros((m, K), dtype=torch.float32, device=dev).scatter_(1, it, vt)  # dense codes
        R = Zt - X @ Dt.T  # residual [m, d]
        # ||x_j||^2 summed in float64 over the batch, as the numpy path's bincount
        sq = torch.zeros(K, dtype=torch.float64, device=dev).index_add_(0, it.reshape(-1),
                                                                         vt.reshape(-1).double() ** 2)
        U = R.T @ X + Dt * sq.float()[None, :]  # [d, K]
        un = torch.sqrt((U.double() ** 2).sum(dim=0))
        ok = torch.from_numpy(np.asarray(used, dtype=bool)).to(dev) & (un > 0)
        Dg = torch.where(ok[None, :], (U / torch.where(ok, un, 1.0)[None, :]).float(), Dt)
        new_val = None
        if codes:
            P = R @ Dg  # [m, K]
            cos = (Dt * Dg).sum(dim=0)
            nv = P.gather(1, it) + vt * cos[it]
            new_val = torch.where(vt != 0, nv, vt).cpu().numpy()
        return np.ascontiguousarray(Dg.cpu().numpy()), new_val
