"""Reviews across retraining seeds: a reviewed atom of the reference seed lends its disposition
to the atom matched to it in every other seed, marked "to confirm".

An atom id names a column of one dictionary fit, so a review never applies to another
seed's atom of the same id; but :func:`evidence.analysis.seeds.dictionary_stability`
pairs each atom with its closest partner in the other seed, and a partner with
``|cos| >= threshold`` is "the same atom" (docs/bundle-format.md, Aggregate bundles).
Its disposition is then a proposal for that seed's reviewer, never a review: it does
not enter that seed's ``reviews.yaml``. An atom without such a partner carries nothing.

:func:`carry_reviews` is pure (reviews and matchings in, rows out) and does not care
where the matching came from; :func:`reference_matchings` turns a
:class:`~evidence.analysis.seeds.Stability` into the matchings it takes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from ..analysis.seeds import Stability
from ..artifacts.reviews import Review

#: status of a carried disposition
TO_CONFIRM = "to confirm"


@dataclass(frozen=True)
class CarriedReview:
    """One reference review considered for one other seed."""

    atom: int  #: the reference seed's atom
    seed: int  #: the other seed
    partner: int | None  #: its matched atom there (None: no atom matched)
    similarity: float | None  #: |cos| of the pair
    review: Review  #: the reference seed's review
    carried: bool  #: whether the disposition carries (partner at or above the threshold)

    @property
    def status(self) -> str:
        """``to confirm`` when carried, else why not."""
        if self.carried:
            return TO_CONFIRM
        if self.partner is None:
            return "not carried: no matched atom"
        return "not carried: partner below the threshold"


def carry_reviews(reviews: Mapping[int, Review], matchings: Mapping[int, tuple[np.ndarray, np.ndarray]],
                  threshold: float) -> list[CarriedReview]:
    """Each review of the reference seed, for each other seed: carried to its partner or not.

    ``reviews``: reference atom id -> current :class:`Review`. ``matchings``: other seed ->
    ``(partner, similarity)``, both [K_ref]: ``partner[i]`` the other seed's atom matched
    to reference atom ``i`` (-1: none), ``similarity[i]`` its |cos| in [0, 1]. A review
    carries when its atom's partner exists and ``similarity >= threshold``. Rows in
    (atom, seed) order.
    """
    if not 0 < threshold <= 1:
        raise ValueError(f"threshold must be in (0, 1], got {threshold}")
    out = []
    for seed in sorted(matchings):
        partner, sim = (np.asarray(a) for a in matchings[seed])
        if partner.shape != sim.shape or partner.ndim != 1:
            raise ValueError(f"seed {seed}: partner {partner.shape} and similarity {sim.shape} must be one [K] shape")
        for atom in sorted(reviews):
            if not 0 <= atom < partner.shape[0]:
                raise ValueError(f"reference atom {atom}: the matching with seed {seed} covers atoms 0.."
                                 f"{partner.shape[0] - 1}")
            p = int(partner[atom])
            s = float(sim[atom]) if p >= 0 else None
            out.append(CarriedReview(atom, seed, p if p >= 0 else None, s, reviews[atom],
                                     p >= 0 and s is not None and s >= threshold))
    return sorted(out, key=lambda c: (c.atom, c.seed))


def reference_matchings(stab: Stability, seeds: Sequence[int], n_atoms: int,
                        reference: int = 0) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Per other seed, ``(partner, similarity)`` [n_atoms] of the reference seed's atoms in ``stab``.

    ``seeds``: the seed of each dictionary index of ``stab``; ``n_atoms``: atoms of the
    reference dictionary; ``reference``: the index of the reference seed. A pair matched the other way round (the reference dictionary
    had more atoms, so the other seed's atoms were matched into it) is inverted;
    reference atoms left without a partner then get -1.
    """
    out = {}
    for p in stab.pairs:
        if reference not in (p.a, p.b):
            continue
        if p.a == reference:
            partner, sim = p.partner.astype(np.int64), np.asarray(p.similarity, np.float64)
            other = p.b
        else:
            # p.partner maps the other seed's atoms into the reference's: invert it
            partner = np.full(n_atoms, -1, np.int64)
            sim = np.zeros(n_atoms, np.float64)
            partner[p.partner] = np.arange(p.partner.size)
            sim[p.partner] = p.similarity
            other = p.a
        if partner.size != n_atoms:
            raise ValueError(f"the reference dictionary has {n_atoms} atoms, its matching with seed "
                             f"{seeds[other]} {partner.size}")
        out[seeds[other]] = (partner, sim)
    return out


#: title of the table of carried reviews in ``seeds.stability`` (a reader imports the name, never the title)
CARRIED_TABLE = "Reviews carried from the reference seed"
CARRIED_COLUMNS = ("reference atom", "disposition", "reviewer", "date", "seed", "matched atom", "|cos|", "status")


def reference_reviews(items: Mapping[str, dict], where: str) -> tuple[dict[int, Review] | None, str]:
    """The current reviews of a seed's bundle ``items`` (its ``gallery.atoms`` item), or (None, why not).

    Why is "" when the bundle has no gallery (nothing to say). A suspect review (its atom
    changed since it was reviewed) is not current and carries nothing.
    """
    from ..artifacts.review_table import GALLERY_ITEM, current_reviews, read_gallery_item
    from ..errors import BundleError

    item = items.get(GALLERY_ITEM)
    if item is None:
        return None, ""
    try:
        return current_reviews(read_gallery_item(item, f"{where}: {GALLERY_ITEM}")), ""
    except BundleError as e:
        return None, str(e)


def carried_rows(carried: Sequence[CarriedReview]) -> list[list]:
    """Rows of :data:`CARRIED_TABLE`, one per (reference review, other seed)."""
    return [[c.atom, c.review.disposition, c.review.reviewer, c.review.date, c.seed, c.partner, c.similarity,
             c.status] for c in carried]
