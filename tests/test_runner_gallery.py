"""Atom galleries: context-window geometry, reviews.yaml validation, and a run on a tiny pipeline."""

import itertools

import numpy as np
import pytest

from evidence.analysis import AnalysisInputError
from evidence.analysis.gallery import (Window, context_window, target_box, top_atoms_by_score, upsample_nearest,
                                       window_offset, window_pixels)
from evidence.artifacts.codes import read_atom_stats
from evidence.bundle.items import validate_item
from evidence.errors import UserError
from evidence.runners.gallery import GalleryRunner, ReviewsError, load_reviews
from evidence.assurance.trace import load_trace

import _tiny_pipeline as tp
from conftest import stage_context

# ----------------------------------------------------------------------------- geometry


@pytest.mark.parametrize("grid, radius", [(1, 1), (3, 1), (5, 1), (6, 2), (4, 0)])
def test_context_window_is_the_clipped_neighbourhood(grid, radius):
    """Brute force: the window holds exactly the patches within `radius` rows and columns of the target."""
    for p in range(grid * grid):
        w = context_window(grid, p, radius)
        r, c = divmod(p, grid)
        want = {(i, j) for i, j in itertools.product(range(grid), repeat=2)
                if abs(i - r) <= radius and abs(j - c) <= radius}
        got = {(i, j) for i in range(w.row0, w.row1) for j in range(w.col0, w.col1)}
        assert got == want, (grid, p)


def test_context_window_at_the_border():
    assert context_window(8, 0) == Window(0, 2, 0, 2)  # top-left corner: cut, not shifted
    assert context_window(8, 63) == Window(6, 8, 6, 8)
    assert context_window(8, 7) == Window(0, 2, 6, 8)  # top-right
    assert context_window(8, 9) == Window(0, 3, 0, 3)  # interior: full 3x3
    with pytest.raises(AnalysisInputError, match="patch_index: expected 0..63"):
        context_window(8, 64)


def test_target_box_and_pixels():
    crop = np.arange(24 * 24).reshape(24, 24)  # 3x3 grid of 8 px patches
    w = context_window(3, 5)  # row 1, col 2: right border
    rows, cols = window_pixels(w, 8)
    part = crop[rows, cols]
    assert part.shape == (24, 16)
    x0, y0, bw, bh = target_box(w, 3, 5, 8)
    np.testing.assert_array_equal(part[y0:y0 + bh, x0:x0 + bw], crop[8:16, 16:24])  # the target's own pixels
    with pytest.raises(AnalysisInputError, match="outside the window"):
        target_box(context_window(3, 0), 3, 8, 8)
    up = upsample_nearest(np.array([[1, 2], [3, 4]]), 3)
    assert up.shape == (6, 6) and (up[:3, 3:] == 2).all() and (up[3:, :3] == 3).all()


@pytest.mark.parametrize("radius", [0, 1, 2])
def test_clipped_windows_keep_the_target_at_the_panel_centre(radius):
    for p in range(16):
        w = context_window(4, p, radius)
        oy, ox = window_offset(w, 4, p, radius)
        x0, y0, _, _ = target_box(w, 4, p, 8)
        assert (ox * 8 + x0, oy * 8 + y0) == (radius * 8, radius * 8), p
        assert oy >= 0 and ox >= 0 and oy + w.row1 - w.row0 <= 2 * radius + 1


def test_top_atoms_by_score_ties_and_mask():
    s = np.array([0.5, 0.9, 0.5, 0.1, 0.9, 0.7])
    m = np.array([True, True, True, True, False, True])
    assert top_atoms_by_score(s, m, 3).tolist() == [1, 5, 0]  # atom 4 masked out; 0 before 2 on a tie
    assert top_atoms_by_score(s, m, 10).tolist() == [1, 5, 0, 2, 3]
    assert top_atoms_by_score(s, ~m, 3).tolist() == [4]


# ----------------------------------------------------------------------------- reviews.yaml

GOOD = """\
3:
  disposition: accepted
  reviewer: A. Reviewer
  date: 2026-12-15
  comment: fires on the threshold bars
"7":
  disposition: unclear
  reviewer: B. Reviewer
  date: "2026-12-14"
"""


def test_reviews_are_read(tmp_path):
    p = tmp_path / "reviews.yaml"
    p.write_text(GOOD)
    r = load_reviews(p, {3, 7, 9})
    assert r[3].disposition == "accepted" and r[3].date == "2026-12-15" and r[3].comment.startswith("fires")
    assert r[7].disposition == "unclear" and r[7].date == "2026-12-14" and r[7].comment == ""
    (tmp_path / "empty.yaml").write_text("")
    assert load_reviews(tmp_path / "empty.yaml", {1}) == {}


@pytest.mark.parametrize("text, message", [
    ("11:\n  disposition: accepted\n  reviewer: A\n  date: 2026-12-15\n", "atom 11: not shown in this gallery"),
    ("3:\n  disposition: maybe\n  reviewer: A\n  date: 2026-12-15\n",
     "atom 3: disposition: expected one of accepted, rejected, unclear, got 'maybe'"),
    ("3:\n  disposition: rejected\n  reviewer: A\n  date: 15/12/2026\n", "atom 3: date: expected a real date"),
    ("3:\n  disposition: rejected\n  reviewer: A\n  date: '2026-02-30'\n", "atom 3: date: expected a real date"),
    ("3:\n  disposition: rejected\n  reviewer: A\n  date: 2026-12-15 10:00:00\n", "atom 3: date: expected a date"),
    ("3:\n  disposition: rejected\n  date: 2026-12-15\n", "atom 3: missing field\\(s\\) reviewer"),
    ("3:\n  disposition: rejected\n  reviewer: ' '\n  date: 2026-12-15\n", "atom 3: reviewer: expected"),
    ("3:\n  disposition: rejected\n  reviewer: A\n  date: 2026-12-15\n  score: 5\n", "atom 3: unknown field"),
    ("atom3:\n  disposition: rejected\n", "atom 'atom3': expected an atom id"),
    ("3: accepted\n", "atom 3: expected a mapping"),
    ("- 3\n", "expected a mapping of atom id"),
    ("3: [unclosed\n", "not valid YAML"),
])
def test_bad_reviews_name_the_file_and_atom(tmp_path, text, message):
    p = tmp_path / "reviews.yaml"
    p.write_text(text)
    with pytest.raises(ReviewsError, match=message) as e:
        load_reviews(p, {3, 7})
    assert str(p) in str(e.value)
    assert isinstance(e.value, UserError)  # the CLI exits 2


# ----------------------------------------------------------------------------- the runner


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    return tp.build(tmp_path_factory.mktemp("tiny_gallery"))


def _run(tmp_path, dirs, gallery=None):
    cfg = tp.config({"gallery": gallery or {}}, stages=("gallery",))
    runner = GalleryRunner()
    from evidence.pipeline.stage_keys import hash_inputs

    ctx = stage_context(tmp_path, "gallery", cfg, upstream=dirs, inputs=hash_inputs(runner, cfg))
    ctx.out_dir.mkdir(parents=True, exist_ok=True)
    runner.run(ctx)
    (item,) = ctx.items
    validate_item(item, objectives=load_trace().objectives, claims=load_trace().claims)
    return ctx, item


def test_gallery_without_reviews_awaits_review(tmp_path, pipeline, one_thread, monkeypatch):
    from evidence.analysis.reliance import reliance_scores
    from evidence.runners.reliance_inputs import head_weights

    monkeypatch.chdir(tmp_path)  # the default reviews.yaml (relative) is absent here
    dirs = pipeline["dirs"]
    ctx, item = _run(tmp_path, dirs, {"top_n": 2, "n_patches": 3})
    m = {k: v["value"] for k, v in item["metrics"].items()}
    # oracle: top-2 of each class by a brute-force sort of the reliance scores
    stats = read_atom_stats(dirs["codes"])
    s = reliance_scores(head_weights(dirs["training"] / "model.pt"), pipeline["D"].astype(np.float64),
                        stats.mean_abs())
    cls = pipeline["classes"]
    want = [j for mask in (cls.contentful, cls.stylistic)
            for j in sorted(np.flatnonzero(mask), key=lambda a: (-s[a], a))[:2]]
    atoms_table, patches_table = item["tables"][:2]
    assert [r[0] for r in atoms_table["rows"]] == want
    assert all(r[4] == "awaiting review" for r in atoms_table["rows"])
    assert m["n_atoms_shown"] == 4 and m["n_awaiting_review"] == 4 and m["n_reviewed"] == 0
    assert "awaiting review" in item["summary"] and ", ".join(map(str, want)) in item["summary"]
    # every non-empty top entry (up to 3) is shown with its stored coefficient
    for j in want:
        rows = [r for r in patches_table["rows"] if r[0] == j]
        n = int((stats.top_image[j, :3] >= 0).sum())
        assert len(rows) == n
        np.testing.assert_allclose([r[6] for r in rows], stats.top_val[j, :n], rtol=1e-6)
        assert [r[5] for r in rows] == stats.top_patch[j, :n].tolist()
    assert m["n_patches_shown"] == len(patches_table["rows"])
    assert len(item["figures"]) == 4
    for f in item["figures"]:
        assert (ctx.out_dir / f["path"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "reviews" not in ctx.input_hashes


def test_gallery_carries_the_reviews(tmp_path, pipeline, one_thread):
    dirs = pipeline["dirs"]
    p = tmp_path / "my_reviews.yaml"
    p.write_text("2:\n  disposition: rejected\n  reviewer: C. Reviewer\n  date: 2026-12-15\n"
                 "  comment: sky texture only\n5:\n  disposition: accepted\n  reviewer: C. Reviewer\n"
                 "  date: 2026-12-15\n")
    ctx, item = _run(tmp_path, dirs, {"atoms": [5, 2, 11], "reviews": str(p)})
    m = {k: v["value"] for k, v in item["metrics"].items()}
    # reviews without a fingerprint are read, but suspect: their atoms still await review
    assert (m["n_reviewed"], m["n_accepted"], m["n_rejected"], m["n_unclear"], m["n_awaiting_review"],
            m["n_suspect"]) == (0, 0, 0, 0, 3, 2)
    rows = {r[0]: r for r in item["tables"][0]["rows"]}
    assert list(rows) == [5, 2, 11]
    assert rows[2][4:] == ["rejected", "C. Reviewer", "2026-12-15", "sky texture only",
                           "suspect: no fingerprint recorded"]
    assert rows[11][1] == "inactive" and rows[11][4] == "awaiting review"
    assert "awaiting review: atoms 5, 2, 11" in item["summary"] and "atom 2 (no fingerprint recorded)" in item["summary"]
    assert ctx.input_hashes["reviews"].startswith("sha256:")  # the file enters the cache key
    assert item["provenance"]["inputs"]["reviews"] == ctx.input_hashes["reviews"]


def test_named_reviews_file_that_is_missing_or_wrong(tmp_path, pipeline):
    dirs = pipeline["dirs"]
    with pytest.raises(UserError, match="input 'reviews' not found"):
        _run(tmp_path, dirs, {"reviews": str(tmp_path / "nope.yaml")})
    p = tmp_path / "r.yaml"
    p.write_text("4:\n  disposition: accepted\n  reviewer: A\n  date: 2026-12-15\n")
    with pytest.raises(ReviewsError, match="atom 4: not shown in this gallery"):
        _run(tmp_path, dirs, {"atoms": [1], "reviews": str(p)})
    with pytest.raises(UserError, match="gallery.atoms: atom id\\(s\\) \\[99\\] do not exist"):
        _run(tmp_path, dirs, {"atoms": [99]})


# ----------------------------------------------------------------------------- figures: examples, histogram, concepts


def _nearest_rank(coef, q):
    """Brute force: the token at percentile q of the nonzero |x| (sorted by |x|, then position)."""
    from fractions import Fraction

    active = sorted((abs(v), i) for i, v in enumerate(coef.tolist()) if v != 0)
    if not active:
        return -1
    return active[min(len(active), max(1, -(-Fraction(str(q)) * len(active) // 100))) - 1][1]


def test_figures_show_the_quantile_tokens_of_the_stored_codes(tmp_path, pipeline, one_thread):
    from evidence.artifacts.codes import read_codes
    from evidence.runners.gallery_figures import atom_examples, split_tokens

    dirs = pipeline["dirs"]
    ctx, item = _run(tmp_path, dirs, {"atoms": [0, 3, 11], "quantiles": [25, 50, 90, 100]})
    codes, stats = read_codes(dirs["codes"]), read_atom_stats(dirs["codes"])
    mask = codes.for_split(stats.topk_split)
    dense = codes.dense(mask)  # the oracle: a brute-force sort of the dense codes of the split
    tokens = split_tokens(codes, stats.topk_split)
    for j in (0, 3, 11):
        examples, coef = atom_examples(j, stats, tokens, 2, [25, 50, 90, 100])
        np.testing.assert_allclose(coef, dense[:, j], rtol=1e-6)
        for ex, q in zip(examples[2:], [25, 50, 90, 100]):
            t = _nearest_rank(dense[:, j], q)
            if t < 0:
                assert ex is None  # atom 11 is never active
                continue
            assert (ex.tag, ex.image, ex.patch) == (f"p{q}", codes.image[mask][t], codes.patch[mask][t])
        assert [e.tag for e in examples[:2] if e] == ["top 1", "top 2"][:sum(e is not None for e in examples[:2])]
    caps = [f["caption"] for f in item["figures"]]
    assert all("25, 50, 90, 100th percentiles of its nonzero |coefficient|" in c for c in caps)
    assert all("original image at its resolution (5x5 patches;" in c for c in caps)
    assert all("concepts not computed" in c for c in caps)  # no concepts stage upstream
    for f in item["figures"]:
        assert (ctx.out_dir / f["path"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the same inputs give the same figure bytes
    _, again = _run(tmp_path / "again", dirs, {"atoms": [0, 3, 11], "quantiles": [25, 50, 90, 100]})
    assert [f["sha256"] for f in again["figures"]] == [f["sha256"] for f in item["figures"]]


def test_the_gallery_fingerprint_covers_every_example_shown(tmp_path, pipeline, one_thread):
    from evidence.artifacts.codes import read_codes
    from evidence.artifacts.reviews import dictionary_fingerprint, gallery_fingerprint

    dirs = pipeline["dirs"]
    codes, stats = read_codes(dirs["codes"]), read_atom_stats(dirs["codes"])
    mask = codes.for_split(stats.topk_split)
    dense = codes.dense(mask)
    atoms = [int(a) for a in np.argsort(-(dense != 0).sum(0), kind="stable")[:2]]  # two active atoms
    rows_of = {}
    for name, quantiles in (("top", []), ("quantiles", [50, 90])):
        _, item = _run(tmp_path / name, dirs, {"atoms": atoms, "n_patches": 2, "quantiles": quantiles})
        tables = {t["title"]: t["rows"] for t in item["tables"]}
        rows_of[name] = {r[0]: r for r in tables["Atom fingerprints"]}
        for j in atoms:  # the bundle alone reproduces the hash: its rows of the two tables, in order
            shown = ([(r[3], r[5], r[6]) for r in tables["Patches shown"] if r[0] == j]
                     + [(r[3], r[5], r[6]) for r in tables["Quantile examples shown"] if r[0] == j])
            assert rows_of[name][j][2] == gallery_fingerprint(shown)
            assert [r[2] for r in tables["Quantile examples shown"] if r[0] == j] == [f"p{q}" for q in quantiles]
    for j in atoms:
        # the oracle: the stored top entries, then the nearest-rank tokens of the dense codes
        top = [(str(codes.row_ids[stats.top_image[j, r]]), int(stats.top_patch[j, r]), float(stats.top_val[j, r]))
               for r in range(min(2, stats.n_viz)) if stats.top_image[j, r] >= 0]
        quant = [(str(codes.row_ids[codes.image[mask][t]]), int(codes.patch[mask][t]), float(dense[t, j]))
                 for t in (_nearest_rank(dense[:, j], q) for q in (50, 90)) if t >= 0]
        assert len(quant) == 2
        assert rows_of["top"][j][1] == rows_of["quantiles"][j][1] == dictionary_fingerprint(pipeline["D"], j)
        assert rows_of["top"][j][2] == gallery_fingerprint(top)
        assert rows_of["quantiles"][j][2] == gallery_fingerprint(top + quant) != rows_of["top"][j][2]


def test_views_are_the_crop_the_model_saw_and_its_original(pipeline):
    from evidence.data.dataset import stage_crop_dataset
    from evidence.data.lard import read_image
    from evidence.runners.gallery_figures import crop_tile, image_tile, read_views

    ds = stage_crop_dataset(pipeline["dirs"]["data"], "val")
    for i in range(len(ds)):
        crop, plan, img = read_views(ds, i)
        want, want_plan = ds.crop_uint8(i)
        np.testing.assert_array_equal(crop, want)
        assert plan == want_plan
        np.testing.assert_array_equal(img, read_image(ds.samples[i]))
    G, P = 3, ds.patch
    tile, box = crop_tile(crop, G, P, 4, 1, 126)  # the centre patch, a full 3x3 window, 3x enlarged
    assert box == (42, 42, 42, 42)
    np.testing.assert_array_equal(tile[42:84:3, 42:84:3], crop[14:28, 14:28])
    tile, rect, px = image_tile(img, plan, G, P, 4, 2, 120)
    assert tile.shape == (120, 120, 3) and tile.dtype == np.uint8
    assert px == pytest.approx(P / plan.geometry.fx)
    # the patch is the middle fifth of a 5x5-patch window (to the rounding of the window to whole pixels)
    assert rect[0] == pytest.approx(48, abs=120 / px) and rect[2] == pytest.approx(24, abs=120 / px)


def _labels(K, grounded_atom, other_atom):
    from evidence.artifacts import concept_labels as cl
    names = np.array(["runway_surface", "threshold_bars", "sky"])
    iou = np.zeros((K, 3))
    iou[grounded_atom, 1], iou[other_atom, 2] = 0.31, 0.05
    best = np.where(iou.max(1) > 0, iou.argmax(1), -1)
    best_iou = np.where(best >= 0, iou.max(1), 0.0)
    ci = np.zeros((K, 2))
    ci[grounded_atom], ci[other_atom] = (0.28, 0.34), (0.01, 0.08)
    precision = np.where(best >= 0, 0.6, 0.0)  # every atom fires on 10 tokens; 0 where it overlaps no concept
    return cl, cl.ConceptLabels(
        names=names, family=np.array(["runway", "runway", "background"]), presence=np.full(3, 0.1),
        n_present=np.array([5, 5, 5]), n_fires=np.full(K, 10), iou=iou, best=best, best_iou=best_iou, best_iou_ci=ci,
        best_agreement=np.where(best >= 0, 1.0, np.nan), precision=precision, grounded=best_iou >= 0.2,
        min_iou=0.2, n_resamples=10, split="val", n_tokens=100)


def test_figures_name_the_concept_of_each_atom(tmp_path, pipeline, one_thread):
    from evidence.errors import ArtifactError

    cl, labels = _labels(tp.K, 3, 5)
    dirs = {**pipeline["dirs"], "concepts": tmp_path / "concepts"}
    dirs["concepts"].mkdir()
    cl.write_concept_labels(dirs["concepts"], labels)
    _, item = _run(tmp_path, dirs, {"atoms": [3, 5, 0], "quantiles": [50]})
    caps = [f["caption"] for f in item["figures"]]
    assert "grounded in threshold_bars (IoU 0.31 [0.28, 0.34], precision 0.60)" in caps[0]
    assert "no concept with IoU >= 0.2" in caps[1] and "no concept with IoU >= 0.2" in caps[2]
    _, short = _labels(tp.K - 1, 3, 5)
    cl.write_concept_labels(dirs["concepts"], short)
    with pytest.raises(ArtifactError, match="concept labels of 11 atoms, the dictionary has 12"):
        _run(tmp_path / "short", dirs, {"atoms": [3], "quantiles": [50]})


@pytest.mark.parametrize("quantiles, message", [
    ([50, 25], "ascending"), ([50, 50], "distinct"), (list(range(1, 10)), "at most 8"),
])
def test_quantiles_are_bounded(quantiles, message):
    from evidence.config import config_from_dict
    from evidence.errors import ConfigError

    with pytest.raises(ConfigError, match=f"gallery.quantiles.*{message}"):
        config_from_dict({"gallery": {"quantiles": quantiles}})
