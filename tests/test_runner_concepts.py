"""The ``concepts`` stage on a tiny pipeline: its labels against an independent recomputation (every concept
plane resized with OpenCV, dense codes, a brute-force IoU), the item, and the artifact's checked reader."""

import cv2
import numpy as np
import pytest

from evidence.analysis.concept_coverage import presence_thresholds
from evidence.analysis.concepts import concept_iou, dense_active
from evidence.artifacts.causal_effects import CausalEffectsFile, write_causal_effects
from evidence.artifacts.codes import read_codes
from evidence.artifacts.concept_labels import read_concept_labels, write_concept_labels
from evidence.artifacts.dataset_info import dataset_root, read_dataset_info
from evidence.artifacts.npzio import read_npz, write_npz
from evidence.assurance.trace import load_trace
from evidence.bundle.items import validate_item
from evidence.data.concept_maps import BIT, CONCEPT_GROUPS, concept_map_for, read_legend
from evidence.data.dataset import stage_crop_dataset
from evidence.errors import ArtifactError
from evidence.runners.concepts import ConceptsRunner

import _tiny_pipeline as tp
from conftest import stage_context


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    base = tmp_path_factory.mktemp("tiny_concepts")
    built = tp.build(base)
    K = tp.K
    abl = base / "ablation"
    abl.mkdir()
    V, R = 4, 5
    rng = np.random.default_rng(3)
    write_causal_effects(abl, CausalEffectsFile(
        atoms=np.array([0, 1, 2, 3]), random=np.array([False, False, True, True]), scores=rng.random(K),
        removal_effect=np.array([0.4, 0.1, 0.3, 0.2]), removal_ci=np.zeros((V, 2)),
        removal_per_corner=np.zeros((V, 4)), removal_samples=np.zeros((R, V)), scrub_effect=np.zeros(V),
        scrub_ci=np.zeros((V, 2)), scrub_per_corner=np.zeros((V, 4)), scrub_samples=np.zeros((R, V)),
        scrub_values=np.zeros((V, 3)), scrub_reference=np.zeros((V, 3), np.int64)))
    built["dirs"]["ablation"] = abl
    return built


def _run(tmp_path, dirs, section=None, name="concepts"):
    cfg = tp.config({"concepts": section or {}}, stages=("concepts",))
    ctx = stage_context(tmp_path, "concepts", cfg, upstream=dirs, name=name)
    ctx.out_dir.mkdir(parents=True, exist_ok=True)
    ConceptsRunner().run(ctx)
    (item,) = ctx.items
    validate_item(item, objectives=load_trace().objectives, claims=load_trace().claims)
    return ctx, item


def _oracle(dirs, names, thresholds):
    """Token x concept presence by resizing every concept plane with cv2 and averaging per patch."""
    codes = read_codes(dirs["codes"])
    root = dataset_root(dirs["data"], read_dataset_info(dirs["data"]))
    legend = read_legend(root)
    ds = stage_crop_dataset(dirs["data"], "val")
    by_id = {s.sample_id: i for i, s in enumerate(ds.samples)}
    G, P = codes.grid, ds.patch
    present = np.zeros((codes.n_tokens, len(names)), bool)
    for t in range(codes.n_tokens):
        i = by_id[str(codes.row_ids[codes.image[t]])]
        plan, s = ds.plan(i), ds.samples[i]
        bits = concept_map_for(root, s, legend)
        gy, gx = divmod(int(codes.patch[t]), G)
        for c, n in enumerate(names):
            if n in CONCEPT_GROUPS:
                continue
            plane = ((bits >> BIT[n]) & 1).astype(np.float32)
            g = plan.geometry
            r = plane if (g.width, g.height) == (g.orig_width, g.orig_height) else \
                cv2.resize(plane, (g.width, g.height), interpolation=cv2.INTER_AREA)
            crop = np.zeros((plan.size, plan.size), np.float32)
            h, w = r.shape
            sx0, sy0 = max(plan.x0, 0), max(plan.y0, 0)
            sx1, sy1 = min(plan.x0 + plan.size, w), min(plan.y0 + plan.size, h)
            crop[sy0 - plan.y0:sy1 - plan.y0, sx0 - plan.x0:sx1 - plan.x0] = r[sy0:sy1, sx0:sx1]
            frac = crop[gy * P:(gy + 1) * P, gx * P:(gx + 1) * P].mean()
            present[t, c] = frac >= thresholds[c] - 1e-6
    for c, n in enumerate(names):
        if n in CONCEPT_GROUPS:
            present[:, c] = present[:, [names.index(m) for m in CONCEPT_GROUPS[n] if m in names]].any(axis=1)
    return present, dense_active(codes.idx, codes.val, codes.n_atoms)


def test_concepts_stage_matches_an_independent_recomputation(tmp_path, pipeline, one_thread):
    ctx, item = _run(tmp_path, pipeline["dirs"], {"n_bootstrap": 30})
    labels = read_concept_labels(ctx.out_dir)
    names = [str(n) for n in labels.names]
    assert "runway_surface" in names and "corners" in names
    thr = np.array([presence_thresholds([n], 0.25, 0.02, 0.5)[0] if n not in CONCEPT_GROUPS else np.nan
                    for n in names])
    np.testing.assert_array_equal(np.isnan(thr), np.isnan(labels.presence))
    present, active = _oracle(pipeline["dirs"], names, thr)
    np.testing.assert_array_equal(labels.n_present, present.sum(0))
    want = concept_iou(active, present)
    np.testing.assert_allclose(labels.iou, want.iou, atol=1e-12)
    np.testing.assert_array_equal(labels.best, want.best)
    assert labels.n_tokens == active.shape[0] and labels.split == "val"
    fires = labels.best >= 0
    assert ((labels.best_iou_ci[fires, 0] <= labels.best_iou[fires] + 1e-12)
            & (labels.best_iou[fires] <= labels.best_iou_ci[fires, 1] + 1e-12)).all()
    m = item["metrics"]
    assert m["n_grounded"]["value"] == int(((want.best >= 0) & (want.best_iou >= 0.04)).sum())
    classes = pipeline["classes"]
    c = names.index("runway_surface")
    assert m["contentful_iou_runway_surface"]["value"] == pytest.approx(want.iou[classes.contentful, c].max())
    a, cc, T = active.sum(0)[classes.contentful], present[:, c].sum(), active.shape[0]
    chance = (a * cc / T) / (a + cc - a * cc / T)
    assert m["iou_null_runway_surface"]["value"] == pytest.approx(chance.max())
    assert m["top_causal_n"]["value"] == 4
    assert 0 <= m["runway_reliance_share_null"]["value"] <= 1
    assert {t["title"] for t in item["tables"]} >= {"Concepts and the atoms grounded in them", "Atoms: best concept"}
    assert item["figures"] and "Concept labels" in item["method"]


def test_config_changes_what_ran(tmp_path, pipeline, one_thread):
    ctx, item = _run(tmp_path, pipeline["dirs"], {"n_bootstrap": 5, "min_iou": 1.0, "presence_area": 0.9,
                                                  "top_causal": 2}, name="c2")
    labels = read_concept_labels(ctx.out_dir)
    assert labels.min_iou == 1.0 and labels.n_resamples == 5
    assert labels.presence[list(labels.names).index("runway_surface")] == 0.9
    assert item["metrics"]["top_causal_n"]["value"] == 2
    assert "runway_surface 0.9" in item["method"] and "5 bootstrap resamples" in item["method"]
    assert item["metrics"]["n_grounded"]["value"] == int((labels.best_iou >= 1.0).sum())


def test_artifact_reader_refuses_inconsistent_labels(tmp_path, pipeline, one_thread):
    ctx, _ = _run(tmp_path, pipeline["dirs"], {"n_bootstrap": 3}, name="c3")
    labels = read_concept_labels(ctx.out_dir)
    path = ctx.out_dir / "atom_concepts.npz"
    keys = ("names", "family", "presence", "n_present", "n_fires", "iou", "best", "best_iou", "best_iou_ci",
            "best_agreement", "precision", "grounded", "min_iou", "n_resamples", "split", "n_tokens")
    d = read_npz(path, "x", keys, "concepts")
    bad = tmp_path / "bad.npz"
    for key, value, msg in (("grounded", ~d["grounded"], "grounded"), ("best", np.full_like(d["best"], 99), "best"),
                            ("family", np.array(["nope"] * d["family"].size), "family"),
                            ("iou", d["iou"] + 2, "iou")):
        write_npz(bad, {**d, key: value})
        with pytest.raises(ArtifactError, match=msg) as e:
            read_concept_labels(bad)
        assert str(bad) in str(e.value)
    write_concept_labels(tmp_path / "again.npz", labels)
    back = read_concept_labels(tmp_path / "again.npz")
    j = int(np.argmax(labels.grounded)) if labels.grounded.any() else 0
    assert back.concept_of(j) == (str(labels.names[labels.best[j]]) if labels.grounded[j] else None)
