"""The inputs of a reliance score, read from a run's upstream stages and checked to belong together.

The ``reliance`` runner scores the atoms and the ``gallery`` runner ranks them by the
same score, so both read the trained head ``W`` (``training``), the dictionary ``D``
(``ksvd``), the per-atom statistics (``codes``) and the atom classes (``content_style``)
here, through the stage context. No runner is registered here.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..artifacts.classes import AtomClasses, read_classes
from ..artifacts.codes import AtomStats, read_atom_stats
from ..artifacts.dictionary import read_dictionary
from ..errors import ArtifactError


def head_weights(model_path) -> np.ndarray:
    """The keypoint head's ``W`` [4, d] float64 from a trained ``model.pt`` (or its stage folder)."""
    from ..artifacts.checkpoint import read_head_weights

    return read_head_weights(model_path)


def check_shapes(W: np.ndarray, D: np.ndarray, stats: AtomStats, classes: AtomClasses) -> None:
    """ArtifactError when the head, dictionary, statistics and classes do not belong together."""
    if W.shape[1] != D.shape[0]:
        raise ArtifactError(f"the trained head works on d = {W.shape[1]} features but the ksvd dictionary atoms "
                            f"have d = {D.shape[0]}: the dictionary was not fitted on this model's tokens")
    if not D.shape[1] == stats.n_atoms == classes.n_atoms:
        raise ArtifactError(f"atom counts disagree: dictionary K = {D.shape[1]}, codes statistics K = "
                            f"{stats.n_atoms}, content_style classes K = {classes.n_atoms}; re-run the stages "
                            f"after ksvd")
    if classes.stats_split != stats.stats_split or classes.domains.tolist() != stats.domains.tolist():
        raise ArtifactError(f"content_style classified atoms on split {classes.stats_split!r} with domains "
                            f"{classes.domains.tolist()}, the codes statistics are on {stats.stats_split!r} with "
                            f"{stats.domains.tolist()}; re-run content_style")


class RelianceInputs(NamedTuple):
    """What a reliance score needs, read from the upstream stages and checked to belong together.

    W [4, d] float64 head weights; D [d, K] float64 dictionary; stats: the codes stage's
    AtomStats; classes: the content_style stage's AtomClasses.
    """

    W: np.ndarray
    D: np.ndarray
    stats: AtomStats
    classes: AtomClasses


def read_reliance_inputs(ctx) -> RelianceInputs:
    """Head, dictionary, statistics and classes of a run's training / ksvd / codes / content_style stages."""
    W = head_weights(ctx.upstream("training"))
    D = read_dictionary(ctx.upstream("ksvd")).astype(np.float64)
    stats = read_atom_stats(ctx.upstream("codes"))
    classes = read_classes(ctx.upstream("content_style"))
    check_shapes(W, D, stats, classes)
    return RelianceInputs(W, D, stats, classes)
