"""Sparse dictionary engine: matching pursuit / batch OMP coding, batched K-SVD, streaming encoder.

Pure numerics (arrays in, arrays out). Samples are rows (``Z`` is ``[n, d]``), the
dictionary is ``[d, K]`` with unit-norm columns, and a sparse code is the pair
``(indices [n, k], values [n, k])`` (see :mod:`evidence.sparse.coding`).

    >>> model = KSVD(n_atoms=512, nnz=8, batch_size=8192, epochs=3, coder="mp", seed=0).fit(Z)
    >>> idx, val = matching_pursuit(Z_new, model.dictionary_, 8)
    >>> variance_explained(Z_new, model.dictionary_, (idx, val))
"""

from ..validation import SparseInputError
from .coding import (DEFAULT_CHUNK, densify, matching_pursuit, merge_duplicates, omp, reconstruct,
                     residual_sq_norms, sparse_encode, variance_explained)
from .ksvd import KSVD
from .stream import StreamingEncoder
from .synthetic import PlantedProblem, atom_recovery, planted_problem, random_dictionary

__all__ = [
    "DEFAULT_CHUNK", "KSVD", "PlantedProblem", "SparseInputError", "StreamingEncoder", "atom_recovery",
    "densify", "matching_pursuit", "merge_duplicates", "omp", "planted_problem", "random_dictionary",
    "reconstruct", "residual_sq_norms", "sparse_encode", "variance_explained",
]
