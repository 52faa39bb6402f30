"""A hand-made bundle with a ``gallery.atoms`` item (review and fingerprint tables, PNG figures) for the
review tests: planted dictionary, panels and reviews, no pipeline."""

from __future__ import annotations

import numpy as np

from evidence.artifacts.review_table import (ATOM_FIGURE, FINGERPRINT_COLUMNS, FINGERPRINT_TABLE, REVIEW_COLUMNS,
                                             REVIEW_TABLE, fingerprint_rows, review_rows)
from evidence.artifacts.reviews import Review, atom_fingerprint, review_state
from evidence.assurance.trace import load_trace
from evidence.bundle.items import figure_entry
from evidence.bundle.store import write_bundle

from conftest import bundle_from, make_item

ATOMS = [4, 1, 2]  #: shown, in gallery order
LABELS = np.array(["inactive", "contentful", "stylistic", "inactive", "contentful", "stylistic"])


def planted_dictionary(seed: int = 0, d: int = 8, K: int = 6) -> np.ndarray:
    """Unit-column float32 [d, K]."""
    D = np.random.default_rng(seed).normal(size=(d, K))
    return (D / np.linalg.norm(D, axis=0)).astype(np.float32)


def panels_of(j: int) -> list[tuple[str, int, float]]:
    """Planted panels (image row id, patch, coefficient) of atom j."""
    return [(f"img-{j}-{r}", 3 * r + j, float(np.float32(1.5 / (r + 1) + j))) for r in range(3)]


def gallery_item(stage, D, reviews: dict[int, Review], panels=panels_of):
    """The gallery.atoms item of ``ATOMS`` with ``reviews`` judged against D and ``panels``; figures under stage."""
    import matplotlib.pyplot as plt

    prints = {j: atom_fingerprint(D, j, panels(j)) for j in ATOMS}
    states = {j: review_state(reviews.get(j), prints[j]) for j in ATOMS}
    scores = np.linspace(1.0, 0.5, D.shape[1])
    rank = np.arange(1, D.shape[1] + 1)
    (stage / "figures").mkdir(parents=True, exist_ok=True)
    figures = []
    for j in ATOMS:
        rel = f"figures/{ATOM_FIGURE.format(j)}"
        plt.imsave(stage / rel, np.random.default_rng(j).random((24, 72)), cmap="gray")
        figures.append(figure_entry(stage, rel, f"Atom {j}: its top patches </script><b>x</b>"))
    awaiting = sum(st.awaiting for st in states.values())
    return make_item("gallery.atoms", {"n_atoms_shown": len(ATOMS), "n_awaiting_review": awaiting},
                     claims=["CLM-CS"], objectives=["EXP-02"], figures=figures,
                     tables=[{"title": REVIEW_TABLE, "columns": list(REVIEW_COLUMNS),
                              "rows": review_rows(ATOMS, LABELS, scores, rank, states)},
                             {"title": FINGERPRINT_TABLE, "columns": list(FINGERPRINT_COLUMNS),
                              "rows": fingerprint_rows(ATOMS, prints, states)}]), prints


def gallery_bundle(tmp_path, D, reviews: dict[int, Review], name: str = "bundle", seed: int = 0):
    """A bundle of ``seed`` whose only item is :func:`gallery_item`; returns (root, current fingerprints)."""
    stage = tmp_path / f"{name}-stage"
    item, prints = gallery_item(stage, D, reviews)
    if not seed:
        return bundle_from(tmp_path, [item], stage, name=name), prints
    item["provenance"] = {**item["provenance"], "seed": seed}
    return write_bundle(tmp_path / name, [item], {item["id"]: stage}, load_trace(), f"{seed:064x}", seed), prints
