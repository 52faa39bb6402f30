"""Streaming sparse encoder: codes plus running per-atom statistics, bounded memory.

Tokens arrive in batches (any sizes) with a domain id, an image id and a patch id
per token. The encoder keeps, per atom ``j`` and domain ``s``:

* ``counts[s, j]``: number of tokens with ``x_j != 0`` (activation counts), and
  ``tokens_per_domain[s]`` so that rates are ``counts / tokens_per_domain[:, None]``;
* ``abs_sums[s, j]``: sum of ``|x_j|`` (``abs_sums.sum(0) / n_tokens`` is ``E|x_j|``
  over all tokens, as used by the head-reliance score ``||W d_j|| E|x_j|``);
* a streaming top-``top_k`` per atom of the largest coefficients (signed ``x_j``, or
  ``|x_j|`` with ``top_by="abs"``) with the token's stream position, image id,
  patch id and domain; ties keep the earlier token;
* optionally the codes themselves (``store_codes``), in stream order, with
  ``uint16`` indices / ``float16`` values as a storage option (k + k numbers per
  token; statistics always use the float32 coefficients before storage rounding);
* optionally (``track_fit``) the sums needed for the stream's variance explained
  (``sum ||z||^2``, ``sum z``, ``sum ||z - D x||^2`` in float64), without the tokens.

Memory is the statistics (O(n_domains * K + K * top_k)), one input chunk and the
stored codes; nothing else grows with the number of tokens.

Exactness: the input is re-blocked into chunks of ``chunk_size`` rows counted from
the first token of the stream, exactly as :func:`evidence.sparse.matching_pursuit`
chunks an in-memory array, so the streamed codes equal the in-memory codes bit for
bit whatever the batch sizes of the stream.
"""

from __future__ import annotations

from typing import Iterable, Mapping, Sequence

import numpy as np

from ..validation import SPARSE as check, Options, SparseInputError
from .coding import CODERS, DEFAULT_CHUNK, make_coder

_INDEX_DTYPES = ("int64", "int32", "uint16")
_VALUE_DTYPES = ("float32", "float16")
_FLOAT16_MAX = float(np.finfo(np.float16).max)


class StreamingEncoder:
    """Encode a stream of token batches against a fixed dictionary (see module docstring).

    Args:
        dictionary: [d, K] unit-norm columns.
        nnz: k, non-zeros per code.
        domains: domain names (``n_domains = len(domains)``), or an int count.
        coder: "mp" (default, the paper's inference coder) or "omp".
        top_k: entries kept per atom (0 disables the top-k).
        top_by: "value" (largest signed coefficient) or "abs" (largest |coefficient|).
        store_codes: keep every token's code in stream order.
        index_dtype / value_dtype: storage dtypes of kept codes ("uint16"/"float16" halve them).
        chunk_size: rows per encoding chunk; equal to the in-memory coder's for exactness.
        block_tokens: tokens per code-storage block. Set it to the expected number of
            tokens to keep the codes in one array from the start (pages are committed
            only as they fill), so :meth:`codes` needs no consolidation copy.
        track_fit: accumulate the reconstruction sums of :meth:`variance_explained`
            (one extra gather-and-add of k atoms per token).
        backend / device: where the coding runs (:mod:`evidence.sparse.backend`; "auto"
            codes float32 MP with torch on a CUDA device, on the numpy path on the CPU).
            The statistics are kept in numpy either way.
    """

    def __init__(self, dictionary, nnz: int, domains: Sequence[str] | int = 1, *, coder: str = "mp",
                 top_k: int = 4, top_by: str = "value", store_codes: bool = False,
                 index_dtype: str = "int64", value_dtype: str = "float32",
                 chunk_size: int = DEFAULT_CHUNK, block_tokens: int = 1 << 18,
                 track_fit: bool = False, backend: str = "auto", device: str = "cpu") -> None:
        D = check.dictionary(dictionary, "dictionary", dtype=np.float32)
        self.d, self.K = D.shape
        self.nnz = check.integer(nnz, "nnz", min_value=1, max_value=self.K)
        if isinstance(domains, (int, np.integer)) and not isinstance(domains, bool):
            self.domains = [str(i) for i in range(check.integer(domains, "domains", min_value=1))]
        else:
            self.domains = [str(x) for x in domains]
            if not self.domains:
                raise SparseInputError("domains: expected at least one domain name")
        check.params({"coder": Options(CODERS), "top_by": Options(("value", "abs")),
                      "index_dtype": Options(_INDEX_DTYPES), "value_dtype": Options(_VALUE_DTYPES)},
                     {"coder": coder, "top_by": top_by, "index_dtype": index_dtype, "value_dtype": value_dtype})
        if index_dtype == "uint16" and self.K > 65536:
            raise SparseInputError(f"index_dtype: uint16 holds at most 65536 atoms, dictionary has K={self.K}")
        self.coder = coder
        self.top_k = check.integer(top_k, "top_k", min_value=0)
        self.top_by = top_by
        self.store_codes = bool(store_codes)
        self.index_dtype = np.dtype(index_dtype)
        self.value_dtype = np.dtype(value_dtype)
        self.chunk_size = check.integer(chunk_size, "chunk_size", min_value=1)
        self._block_tokens = check.integer(block_tokens, "block_tokens", min_value=1)
        self._coder = make_coder(D, self.nnz, coder, np.float32, backend, device)
        self.dictionary = self._coder.D
        S, K = len(self.domains), self.K
        self.n_tokens = 0
        self.tokens_per_domain = np.zeros(S, dtype=np.int64)
        self.counts = np.zeros((S, K), dtype=np.int64)
        self.abs_sums = np.zeros((S, K), dtype=np.float64)
        t = self.top_k
        self.top_values = np.full((K, t), -np.inf, dtype=np.float32)
        self.top_position = np.full((K, t), -1, dtype=np.int64)
        self.top_image = np.full((K, t), -1, dtype=np.int64)
        self.top_patch = np.full((K, t), -1, dtype=np.int64)
        self.top_domain = np.full((K, t), -1, dtype=np.int64)
        # input buffer of one chunk (re-blocking for exactness)
        self._buf_z = np.empty((self.chunk_size, self.d), dtype=np.float32)
        self._buf_ids = np.empty((3, self.chunk_size), dtype=np.int64)
        self._buf_n = 0
        self._blocks: list[tuple[np.ndarray, np.ndarray]] = []
        self._block_fill = 0
        self._finalized = False
        self.track_fit = bool(track_fit)
        self.sum_sq = 0.0  # sum ||z||^2 (track_fit)
        self.sum_z = np.zeros(self.d, dtype=np.float64)  # sum z (track_fit)
        self.residual_sq = 0.0  # sum ||z - D x||^2 (track_fit)
        self._Dt = np.ascontiguousarray(self.dictionary.T) if self.track_fit else None

    # ------------------------------------------------------------------ input
    def update(self, Z, *, domain, image, patch) -> None:
        """Add one batch: Z [n, d]; domain, image, patch: int arrays [n] (or scalars for the batch)."""
        if self._finalized:
            raise SparseInputError("StreamingEncoder.update: the stream is finalized; create a new encoder")
        Z = check.float_matrix(Z, "Z", n_cols=self.d, cols_name="d", dtype=np.float32, allow_empty=True)
        n = Z.shape[0]
        ids = np.empty((3, n), dtype=np.int64)
        for r, (name, v) in enumerate((("domain", domain), ("image", image), ("patch", patch))):
            ids[r] = self._as_ids(v, name, n)
        bad = (ids[0] < 0) | (ids[0] >= len(self.domains))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise SparseInputError(f"domain: expected ids in [0, {len(self.domains)}) "
                                   f"({', '.join(self.domains)}), got {int(ids[0, i])} at row {i}")
        pos = 0
        cs = self.chunk_size
        if self._buf_n:
            take = min(cs - self._buf_n, n)
            self._buf_z[self._buf_n:self._buf_n + take] = Z[:take]
            self._buf_ids[:, self._buf_n:self._buf_n + take] = ids[:, :take]
            self._buf_n += take
            pos = take
            if self._buf_n == cs:
                self._encode(self._buf_z, self._buf_ids)
                self._buf_n = 0
        while n - pos >= cs:
            self._encode(Z[pos:pos + cs], ids[:, pos:pos + cs])
            pos += cs
        rest = n - pos
        if rest:
            self._buf_z[:rest] = Z[pos:]
            self._buf_ids[:, :rest] = ids[:, pos:]
            self._buf_n = rest

    @staticmethod
    def _as_ids(v, name: str, n: int) -> np.ndarray:
        a = np.asarray(v)
        if a.ndim == 0:
            a = np.full(n, a)
        if a.shape != (n,):
            raise SparseInputError(f"{name}: expected a scalar or an array of shape [{n}] (one per token), "
                                   f"got shape {a.shape}")
        if n and a.dtype.kind not in "iu":
            if a.dtype.kind == "f" and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
                a = a.astype(np.int64)
            else:
                raise SparseInputError(f"{name}: expected integer ids, got dtype {a.dtype}")
        return a.astype(np.int64, copy=False)

    def consume(self, batches: Iterable) -> "StreamingEncoder":
        """Feed every batch of an iterator, then :meth:`finalize`. Returns self.

        A batch is a mapping with keys ``Z`` (or ``tokens``), ``domain``, ``image``,
        ``patch``, or a tuple ``(Z, domain, image, patch)``.
        """
        for i, b in enumerate(batches):
            if isinstance(b, Mapping):
                z = b["Z"] if "Z" in b else b.get("tokens")
                if z is None or not {"domain", "image", "patch"} <= set(b):
                    raise SparseInputError(f"batch {i}: expected keys Z (or tokens), domain, image, patch; "
                                           f"got {sorted(b)}")
                self.update(z, domain=b["domain"], image=b["image"], patch=b["patch"])
            else:
                try:
                    z, dom, img, pat = b
                except (TypeError, ValueError):
                    raise SparseInputError(f"batch {i}: expected (Z, domain, image, patch) or a mapping") from None
                self.update(z, domain=dom, image=img, patch=pat)
        return self.finalize()

    def finalize(self) -> "StreamingEncoder":
        """Encode the buffered remainder; afterwards the statistics are complete."""
        if not self._finalized:
            if self._buf_n:
                self._encode(self._buf_z[:self._buf_n], self._buf_ids[:, :self._buf_n])
                self._buf_n = 0
            self._finalized = True
        return self

    # ------------------------------------------------------------------ work
    def _encode(self, Z: np.ndarray, ids: np.ndarray) -> None:
        idx, val = self._coder.encode(Z, self.chunk_size)
        m, k = idx.shape
        K, S = self.K, len(self.domains)
        dom = ids[0]
        self.tokens_per_domain += np.bincount(dom, minlength=S)
        key = (dom[:, None] * K + idx).ravel()
        vflat = val.ravel()
        nz = vflat != 0
        self.counts += np.bincount(key[nz], minlength=S * K).reshape(S, K)
        self.abs_sums += np.bincount(key, weights=np.abs(vflat).astype(np.float64),
                                     minlength=S * K).reshape(S, K)
        if self.top_k:
            self._update_top(idx, val, ids)
        if self.store_codes:
            self._store(idx, val)
        if self.track_fit:
            self._track(Z, idx, val)
        self.n_tokens += m

    def _track(self, Z: np.ndarray, idx: np.ndarray, val: np.ndarray) -> None:
        # the residual in float32 (as the codes), its squares summed in float64: 3x faster than
        # a float64 residual and within ~1e-7 of it relative to ||z||^2
        r = Z.copy()
        for t in range(idx.shape[1]):
            r -= val[:, t, None] * self._Dt[idx[:, t]]
        self.sum_sq += float(np.einsum("ij,ij->", Z, Z, dtype=np.float64))
        self.sum_z += Z.sum(axis=0, dtype=np.float64)
        self.residual_sq += float(np.einsum("ij,ij->", r, r, dtype=np.float64))

    def _update_top(self, idx: np.ndarray, val: np.ndarray, ids: np.ndarray) -> None:
        m, k = idx.shape
        t = self.top_k
        atom = idx.ravel()
        score = val.ravel() if self.top_by == "value" else np.abs(val.ravel())
        row = np.repeat(np.arange(m), k)
        # a candidate must be a real activation and beat the atom's current t-th entry
        # (strictly: on ties the earlier token, already kept, wins)
        keep = (val.ravel() != 0) & (score > self.top_values[atom, t - 1])
        if not keep.any():
            return
        atom, score, row = atom[keep], score[keep], row[keep]
        old_atom = np.repeat(np.arange(self.K), t)
        all_atom = np.concatenate([old_atom, atom])
        all_score = np.concatenate([self.top_values.ravel(), score.astype(np.float32)])
        all_pos = np.concatenate([self.top_position.ravel(), self.n_tokens + row])
        all_img = np.concatenate([self.top_image.ravel(), ids[1, row]])
        all_pat = np.concatenate([self.top_patch.ravel(), ids[2, row]])
        all_dom = np.concatenate([self.top_domain.ravel(), ids[0, row]])
        # empty slots (position -1, score -inf) sort last; ties -> earlier stream position
        pos_key = np.where(all_pos < 0, np.iinfo(np.int64).max, all_pos)
        order = np.lexsort((pos_key, -all_score.astype(np.float64), all_atom))
        a_sorted = all_atom[order]
        start = np.searchsorted(a_sorted, np.arange(self.K))
        rank = np.arange(order.size) - start[a_sorted]
        sel = rank < t
        o, a, r = order[sel], a_sorted[sel], rank[sel]
        self.top_values[a, r] = all_score[o]
        self.top_position[a, r] = all_pos[o]
        self.top_image[a, r] = all_img[o]
        self.top_patch[a, r] = all_pat[o]
        self.top_domain[a, r] = all_dom[o]

    def _store(self, idx: np.ndarray, val: np.ndarray) -> None:
        if self.value_dtype == np.float16:
            big = np.abs(val) > _FLOAT16_MAX
            if big.any():
                raise SparseInputError(
                    f"value_dtype float16 cannot hold coefficient {float(val[big][0]):.6g} "
                    f"(|x| > {_FLOAT16_MAX:g}); use value_dtype='float32'")
        m = idx.shape[0]
        s = 0
        while s < m:
            if not self._blocks or self._block_fill == self._blocks[-1][0].shape[0]:
                self._blocks.append((np.empty((self._block_tokens, self.nnz), self.index_dtype),
                                     np.empty((self._block_tokens, self.nnz), self.value_dtype)))
                self._block_fill = 0
            bi, bv = self._blocks[-1]
            take = min(m - s, bi.shape[0] - self._block_fill)
            bi[self._block_fill:self._block_fill + take] = idx[s:s + take]
            bv[self._block_fill:self._block_fill + take] = val[s:s + take]
            self._block_fill += take
            s += take

    # ------------------------------------------------------------------ results
    def codes(self) -> tuple[np.ndarray, np.ndarray]:
        """Stored codes in stream order: (indices [n_tokens, k], values [n_tokens, k]).

        Needs ``store_codes=True``. The storage blocks are consolidated into one array
        pair, freeing each block once copied (peak: the codes plus one block).
        """
        if not self.store_codes:
            raise SparseInputError("codes: this encoder was created with store_codes=False")
        if not self._finalized:
            raise SparseInputError("codes: call finalize() (or consume()) first")
        if len(self._blocks) == 1:  # one storage block: views, no copy
            bi, bv = self._blocks[0]
            return bi[:self._block_fill], bv[:self._block_fill]
        n = self.n_tokens
        out_i = np.empty((n, self.nnz), self.index_dtype)
        out_v = np.empty((n, self.nnz), self.value_dtype)
        s = 0
        blocks, self._blocks = self._blocks, []
        for b in range(len(blocks)):
            bi, bv = blocks[b]
            blocks[b] = None  # free each block once copied: peak ~ codes + one block
            take = bi.shape[0] if b < len(blocks) - 1 else self._block_fill
            out_i[s:s + take] = bi[:take]
            out_v[s:s + take] = bv[:take]
            s += take
            del bi, bv
        self._blocks = [(out_i, out_v)]
        self._block_fill = n
        return out_i, out_v

    @property
    def abs_sum(self) -> np.ndarray:
        """Sum of |x_j| over all domains, [K] float64."""
        return self.abs_sums.sum(axis=0)

    def rates(self) -> np.ndarray:
        """Activation rate per domain and atom, ``counts / tokens_per_domain`` [n_domains, K].

        NaN for a domain without tokens.
        """
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.counts / self.tokens_per_domain[:, None].astype(np.float64)

    def mean_abs(self) -> np.ndarray:
        """``E|x_j|`` over every token of the stream, [K] float64 (NaN if no tokens)."""
        return self.abs_sum / self.n_tokens if self.n_tokens else np.full(self.K, np.nan)

    def variance_explained(self) -> float:
        """``1 - sum ||z - D x||^2 / sum ||z - mean z||^2`` over the stream (needs ``track_fit``).

        The same quantity as :func:`evidence.sparse.variance_explained` on all the
        stream's tokens, from float64 running sums; NaN when the tokens have no variance.
        """
        if not self.track_fit:
            raise SparseInputError("variance_explained: this encoder was created with track_fit=False")
        if not self._finalized:
            raise SparseInputError("variance_explained: call finalize() (or consume()) first")
        n = self.n_tokens
        total = self.sum_sq - (float(self.sum_z @ self.sum_z) / n if n else 0.0)
        return 1.0 - self.residual_sq / total if total > 0 else float("nan")

    def statistics(self) -> dict[str, np.ndarray]:
        """All statistics as plain arrays (e.g. for ``np.savez``)."""
        return {
            "domains": np.asarray(self.domains), "n_tokens": np.int64(self.n_tokens),
            "tokens_per_domain": self.tokens_per_domain, "counts": self.counts, "abs_sums": self.abs_sums,
            "top_values": self.top_values, "top_position": self.top_position, "top_image": self.top_image,
            "top_patch": self.top_patch, "top_domain": self.top_domain,
        }
