"""The reviews as the ``gallery.atoms`` item records them: its two review tables, written by the
``gallery`` runner and read back from a bundle by ``evidence review`` and the seeds aggregate.

A bundle holds no stage artifact, so what a later reader needs of a review is in the
item: per shown atom its class, reliance score and rank, the disposition with reviewer,
date and comment (:data:`REVIEW_TABLE`), and the atom's fingerprint now next to the one
its review recorded (:data:`FINGERPRINT_TABLE`, full ``sha256:`` values). A reader
imports these names, never the titles.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from ..errors import BundleError
from .reviews import AWAITING, Fingerprint, Review, ReviewState, review_state

#: the item that carries the galleries and their reviews
GALLERY_ITEM = "gallery.atoms"
REVIEW_TABLE = "Atoms shown and their review"
REVIEW_COLUMNS = ("atom", "class", "reliance score", "rank", "disposition", "reviewer", "date", "comment", "review")
FINGERPRINT_TABLE = "Atom fingerprints"
FINGERPRINT_COLUMNS = ("atom", "dictionary (now)", "gallery (now)", "dictionary (reviewed)", "gallery (reviewed)")
#: file name of atom j's gallery figure (``ATOM_FIGURE.format(j)``), under the stage's figures/
ATOM_FIGURE = "gallery_atom_{:05d}.png"


@dataclass(frozen=True)
class ShownAtom:
    """One atom of a gallery item: what it is, its fingerprint now, and its review's state."""

    atom: int
    label: str  #: contentful / stylistic / inactive
    score: float  #: reliance score
    rank: int  #: among all atoms by reliance score, 1 = highest
    current: Fingerprint
    state: ReviewState


def review_rows(atoms: Sequence[int], labels, scores, rank, states: Mapping[int, ReviewState]) -> list[list]:
    """Rows of :data:`REVIEW_TABLE`, one per shown atom in ``atoms`` order.

    ``labels``, ``scores``, ``rank``: [K] per atom; ``states``: atom -> its :class:`ReviewState`.
    A suspect review keeps its disposition and says ``suspect: ...`` in the last column.
    """
    rows = []
    for j in atoms:
        st = states[j]
        r = st.review
        rows.append([int(j), str(labels[j]), float(scores[j]), int(rank[j]),
                     *((r.disposition, r.reviewer, r.date, r.comment) if r else (AWAITING, "", "", "")), st.text()])
    return rows


def fingerprint_rows(atoms: Sequence[int], current: Mapping[int, Fingerprint],
                     states: Mapping[int, ReviewState]) -> list[list]:
    """Rows of :data:`FINGERPRINT_TABLE`: the fingerprint now, and the reviewed one (null: none recorded)."""
    rows = []
    for j in atoms:
        r = states[j].review
        rec = r.fingerprint if r is not None else None
        rows.append([int(j), *current[j], *(rec if rec is not None else (None, None))])
    return rows


def _table(item: Mapping[str, Any], title: str, columns: Sequence[str], where: str) -> list:
    for t in item.get("tables", []):
        if t.get("title") == title:
            if tuple(t.get("columns", ())) != tuple(columns):
                raise BundleError(f"{where}: table {title!r}: expected the columns {', '.join(columns)}, got "
                                  f"{', '.join(map(str, t.get('columns', ())))} (written by another evidence?)")
            return t["rows"]
    raise BundleError(f"{where}: no table {title!r} (a gallery item written before review fingerprints; run the "
                      f"gallery stage again)")


def _rows(rows: Any, title: str, columns: Sequence[str], where: str, types: Mapping[int, Any]) -> list:
    """``rows`` checked: a list of rows of ``len(columns)`` cells, cell i of type ``types[i]`` (bool never an int)."""
    if not isinstance(rows, list):
        raise BundleError(f"{where}: table {title!r}: expected a list of rows")
    for k, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != len(columns):
            raise BundleError(f"{where}: table {title!r}, row {k}: expected {len(columns)} cells "
                              f"({', '.join(columns)})")
        for i, kind in types.items():
            if isinstance(row[i], bool) or not isinstance(row[i], kind):
                want = {int: "an integer", str: "text"}.get(kind, "a number")
                raise BundleError(f"{where}: table {title!r}, row {k}: {columns[i]}: expected {want}, got "
                                  f"{type(row[i]).__name__}")
    return rows


def read_gallery_item(item: Mapping[str, Any], where: str) -> list[ShownAtom]:
    """The shown atoms of a ``gallery.atoms`` item, in table order, their review state recomputed.

    ``where`` names the item for messages (e.g. ``BUNDLE/items/gallery.atoms.json``).
    Raises :class:`~evidence.errors.BundleError` when a table is missing, has other columns,
    or the two tables list different atoms.
    """
    reviews = _rows(_table(item, REVIEW_TABLE, REVIEW_COLUMNS, where), REVIEW_TABLE, REVIEW_COLUMNS, where,
                    {0: int, 1: str, 2: (int, float), 3: int, 4: str})
    prints = {row[0]: row for row in _rows(_table(item, FINGERPRINT_TABLE, FINGERPRINT_COLUMNS, where),
                                           FINGERPRINT_TABLE, FINGERPRINT_COLUMNS, where, {0: int})}
    if [r[0] for r in reviews] != list(prints):
        raise BundleError(f"{where}: the tables {REVIEW_TABLE!r} and {FINGERPRINT_TABLE!r} list different atoms")
    out = []
    for row in reviews:
        atom, label, score, rank, disp, reviewer, date, comment, _ = row
        fp = prints[atom]
        if disp != AWAITING and not all(isinstance(v, str) for v in (reviewer, date, comment)):
            raise BundleError(f"{where}: table {REVIEW_TABLE!r}: atom {atom}: reviewer, date and comment must be "
                              f"text")
        if not all(v is None or isinstance(v, str) for v in fp[1:5]):
            raise BundleError(f"{where}: table {FINGERPRINT_TABLE!r}: atom {atom}: a fingerprint must be text")
        current = Fingerprint(*fp[1:3])
        recorded = Fingerprint(*fp[3:5]) if all(v is not None for v in fp[3:5]) else None
        review = None if disp == AWAITING else Review(disp, reviewer, date, comment, recorded)
        if not all(isinstance(v, str) for v in current):
            raise BundleError(f"{where}: atom {atom}: no current fingerprint")
        out.append(ShownAtom(int(atom), str(label), float(score), int(rank), current, review_state(review, current)))
    return out


def current_reviews(atoms: Sequence[ShownAtom]) -> dict[int, Review]:
    """atom -> review of the atoms whose review is current (neither suspect nor absent)."""
    return {a.atom: a.state.review for a in atoms if not a.state.awaiting and a.state.review is not None}

