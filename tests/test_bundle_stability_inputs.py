"""The stability inputs a seed's bundle attaches, and ``seeds.stability`` from bundles alone.

Planted truth: seed b's embedding space is seed a's rotated (z_b = Q z_a), its dictionary
is Q D with the atoms permuted and sign-flipped, and its pool holds the same tokens in
another order. The aligned matching must then find every atom (|cos| = 1) and keep every
class; the aggregate of the run folders must equal the aggregate of their bundles copied
elsewhere with the run folders deleted.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from evidence.artifacts import stability_inputs as si
from evidence.artifacts.classes import AtomClasses, read_classes, write_classes
from evidence.artifacts.dictionary import read_dictionary, write_dictionary
from evidence.artifacts.layout import stage_dir
from evidence.artifacts.pool import Pool, write_pool
from evidence.assurance.trace import load_trace
from evidence.bundle.signing import generate_key, sign_bundle
from evidence.bundle.store import check_bundle, write_bundle
from evidence.bundle.trust import open_bundle
from evidence.config import config_from_dict
from evidence.errors import ArtifactError, BundleError, UserError
from evidence.fsutil import write_json_atomic
from evidence.pipeline.assembly import assemble, bundle_is_current
from evidence.study.aggregate import aggregate_runs

from conftest import make_item

D_MODEL, K, N_IMAGES, N_PATCHES, DOMAINS = 12, 10, 2500, 1, ["day", "dusk", "night"]
STAGES = ["embeddings", "ksvd", "content_style", "reliance"]


def _world():
    """Seed a's dictionary, classes and pool tokens, and a rotation Q [d, d]."""
    from scipy.stats import special_ortho_group

    rng = np.random.default_rng(0)
    D = rng.normal(size=(D_MODEL, K))
    D = (D / np.linalg.norm(D, axis=0)).astype(np.float32)
    rates = rng.uniform(0.05, 0.6, size=(K, len(DOMAINS)))
    rates[-1] = 0.0  # an inactive atom
    n = N_IMAGES * (1 + N_PATCHES)
    Z = rng.normal(size=(n, D_MODEL)).astype(np.float32)
    image = np.repeat(np.arange(N_IMAGES), 1 + N_PATCHES)
    patch = np.tile(np.r_[-1, 3 + np.arange(N_PATCHES)], N_IMAGES)
    Q = special_ortho_group.rvs(D_MODEL, random_state=1)
    return D, rates, (Z, image, patch), Q


def _classes(rates):
    """The split of docs/method.md, "Content vs style": contentful iff CV below the active atoms' median."""
    active = rates.max(1) > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        cv = np.where(active, rates.std(1) / rates.mean(1), np.nan)
    thr = float(np.median(cv[active]))
    return AtomClasses(cv=cv, active=active, contentful=active & (cv < thr),
                       agreement=np.where(active, 1.0, np.nan), rates=rates, threshold=thr,
                       min_agreement=0.95, n_resamples=10, stats_split="val", domains=np.array(DOMAINS))


def seed_run(tmp_path, seed: int, world, rotate: bool, share: float):
    """A run folder of ``seed`` with the stages' artifacts and items, and its bundle assembled."""
    D, rates, (Z, image, patch), Q = world
    rng = np.random.default_rng(100 + seed)
    out = tmp_path / f"seed-{seed}"
    perm = rng.permutation(K) if rotate else np.arange(K)
    signs = rng.choice([-1.0, 1.0], size=K) if rotate else np.ones(K)
    Dk = ((Q @ D if rotate else D)[:, perm] * signs).astype(np.float32)
    Dk /= np.linalg.norm(Dk, axis=0)
    write_dictionary(stage_dir(out, "ksvd"), Dk, np.array([0]))
    write_classes(stage_dir(out, "content_style"), _classes(rates[perm]))
    order = rng.permutation(Z.shape[0])  # the same tokens, pooled in another order
    Zk = (Z @ Q.T if rotate else Z).astype(np.float32)[order]
    row_ids = np.array([f"img-{i:05d}" for i in range(N_IMAGES)])
    write_pool(stage_dir(out, "embeddings"), Pool(Z=Zk, is_cls=patch[order] < 0, image=image[order],
                                                  patch=patch[order], domain=image[order] % 3, row_ids=row_ids,
                                                  domains=np.array(DOMAINS)))
    items = {"embeddings": make_item("embeddings.pool", {"n_tokens": int(Z.shape[0])}),
             "ksvd": make_item("ksvd.fit", {"variance_explained": 0.9 + 0.01 * seed}),
             "content_style": make_item("content_style.split", {"n_contentful": 4}),
             "reliance": make_item("reliance.split", {"content_share": share})}
    for stage, item in items.items():
        item["provenance"] = {**item["provenance"], "seed": seed}
        write_json_atomic(stage_dir(out, stage) / "items" / f"{item['id']}.json", item)
    config = config_from_dict({"run": {"seed": seed, "stages": STAGES}})
    assemble(config, load_trace(), out, STAGES)
    return out, config, perm


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("runs")
    world = _world()
    built = [seed_run(tmp, 0, world, False, 0.8), seed_run(tmp, 1, world, True, 0.7)]
    return tmp, world, built


def _copy_bundles(runs_, dest):
    dest.mkdir()
    out = []
    for run, _, _ in runs_:
        shutil.copytree(run / "bundle", dest / run.name)
        out.append(dest / run.name)
    return out


def _content(bundle) -> dict:
    """Everything of an aggregate but the figures' bytes and times: items minus provenance times."""
    _, b = check_bundle(bundle)
    return {iid: {k: v for k, v in it.items() if k != "provenance"} for iid, it in b.items.items()}


# ----------------------------------------------------------------------------- attachments


def test_the_bundle_attaches_the_inputs_as_evidence(runs):
    _, world, [(run, config, _), _] = runs
    bundle = run / "bundle"
    problems, b = check_bundle(bundle)
    assert not problems
    m = b.manifest
    for rel in (si.DICTIONARY, si.CLASSES, si.TOKENS):
        assert rel in m["files"]  # listed, hashed into the id, covered by a signature
    field = m[si.MANIFEST_FIELD]
    assert field["dictionary"] == {"path": si.DICTIONARY, "shape": [D_MODEL, K]}
    n_pool = N_IMAGES * (1 + N_PATCHES)
    tok = field["alignment_tokens"]
    assert (tok["n_tokens"], tok["n_pool"], tok["n_max"], tok["dim"]) == (si.MAX_ALIGNMENT_TOKENS, n_pool,
                                                                          si.MAX_ALIGNMENT_TOKENS, D_MODEL)
    inp = si.read_stability_inputs(bundle, m, verified=True)
    np.testing.assert_array_equal(inp.dictionary, read_dictionary(stage_dir(run, "ksvd")))  # to the bit
    np.testing.assert_array_equal(inp.labels, read_classes(stage_dir(run, "content_style")).labels())
    # half the budget CLS (every image has one), the rest patch tokens; each the pool's own rows
    assert int((inp.tokens.patch < 0).sum()) == si.MAX_ALIGNMENT_TOKENS // 2
    Z, image, patch = world[2]
    key_row = {(f"img-{i:05d}", int(p)): r for r, (i, p) in enumerate(zip(image, patch))}
    rows = [key_row[k] for k in inp.tokens.keys()]
    np.testing.assert_array_equal(inp.tokens.Z, Z[rows])
    assert bundle_is_current(bundle, config, load_trace(), STAGES)
    # the sizes of docs/bundle-format.md, "Stability inputs": float32 rows plus small headers
    sizes = {rel: (bundle / rel).stat().st_size for rel in (si.DICTIONARY, si.TOKENS)}
    assert sizes[si.DICTIONARY] == pytest.approx(4 * D_MODEL * K, abs=400)
    assert sizes[si.TOKENS] < 4 * D_MODEL * si.MAX_ALIGNMENT_TOKENS + 16 * si.MAX_ALIGNMENT_TOKENS \
        + 48 * N_IMAGES + 2000


def test_the_sample_depends_on_token_identity_alone():
    """Brute force: the same tokens in any order give the same tokens, CLS first, lowest hash first."""
    rng = np.random.default_rng(4)
    rows = np.array([f"r{i}" for i in range(50) for _ in range(3)])
    patch = np.tile([-1, 5, 9], 50)
    pick = si.sample_tokens(rows, patch, 40)
    perm = rng.permutation(rows.size)
    again = si.sample_tokens(rows[perm], patch[perm], 40)
    assert [(rows[i], patch[i]) for i in pick] == [(rows[perm][i], patch[perm][i]) for i in again]
    h = si.token_hashes(rows, patch)
    cls, pat = np.flatnonzero(patch < 0), np.flatnonzero(patch >= 0)
    assert list(pick[:20]) == list(cls[np.argsort(h[cls])][:20])  # half the budget CLS, lowest hash first
    assert list(pick[20:]) == list(pat[np.argsort(h[pat])][:20])
    # a pool naming each image once hashes the same; planted ties are broken by row id, then patch
    ids, image = np.unique(rows, return_inverse=True)
    assert (si.image_token_hashes(ids, image, patch) == h).all()
    tied = si.sample_tokens(rows[::-1], patch[::-1], 40, hashes=np.zeros(rows.size, np.uint64))
    got = [(rows[::-1][i], patch[::-1][i]) for i in tied]
    assert got[:20] == sorted(got[:20]) and got[20:] == sorted(got[20:])
    few = si.sample_tokens(rows[:6], patch[:6], 40)  # fewer tokens than the budget: all of them
    assert sorted(few) == list(range(6))
    assert len(si.sample_tokens(rows[patch < 0], patch[patch < 0], 40)) == 40  # no patch tokens: CLS fill it


def test_a_run_without_ksvd_attaches_nothing(tmp_path):
    files, field = si.write_stability_inputs(tmp_path, ["data"], tmp_path / "work")
    assert files == {} and field == {}


def _rewrite(bundle, rel, arrays, tmp_path):
    """Replace attachment ``rel`` of a bundle by ``arrays`` and re-record the manifest (a forged producer)."""
    from evidence.artifacts.npzio import write_npz
    from evidence.bundle.manifest import add_to_manifest

    write_npz(bundle / rel, arrays)
    add_to_manifest(bundle, [rel])


def test_bad_attachments_are_refused_naming_the_file(runs, tmp_path):
    [b0, _] = _copy_bundles(runs[2], tmp_path / "copies")
    good = (b0 / si.DICTIONARY).read_bytes()
    D = runs[1][0].copy()
    D[:, 0] *= 2  # not unit norm
    _rewrite(b0, si.DICTIONARY, {"D": D}, tmp_path)
    m = json.loads((b0 / "manifest.json").read_text())
    with pytest.raises(ArtifactError, match=r"dictionary.npz: D: expected unit-norm atoms"):
        si.read_stability_inputs(b0, m, verified=True)
    _rewrite(b0, si.DICTIONARY, {"D": D, "extra": np.zeros(2)}, tmp_path)
    m = json.loads((b0 / "manifest.json").read_text())
    with pytest.raises(ArtifactError, match=r"dictionary.npz: .*unexpected member"):
        si.read_stability_inputs(b0, m, verified=True)
    # the manifest names a file it does not list
    from evidence.bundle.manifest import add_to_manifest

    (b0 / si.DICTIONARY).write_bytes(good)
    add_to_manifest(b0, [si.DICTIONARY])
    m = json.loads((b0 / "manifest.json").read_text())
    assert si.read_stability_inputs(b0, m, verified=True).tokens is not None
    del m["files"][si.TOKENS]
    with pytest.raises(BundleError, match=r"stability_inputs.alignment_tokens names .*alignment_tokens.npz"):
        si.read_stability_inputs(b0, m, verified=False)
    # bytes changed after verification: the hash is checked as they are read
    m = json.loads((b0 / "manifest.json").read_text())
    (b0 / si.CLASSES).write_bytes((b0 / si.CLASSES).read_bytes()[:-3] + b"xyz")
    with pytest.raises(BundleError, match="changed after the bundle was verified"):
        si.read_stability_inputs(b0, m, verified=True)


def test_bad_classes_and_tokens_are_refused(tmp_path):
    from evidence.artifacts.npzio import write_npz

    p = tmp_path / "c.npz"
    write_npz(p, {"cv": np.array([0.1, 0.5, np.nan]), "active": np.array([True, True, False]),
                  "contentful": np.array([False, False, False]), "threshold": np.float64(0.3)})
    with pytest.raises(ArtifactError, match="c.npz: contentful: expected exactly .* atom 0"):
        si.parse_labels(p.read_bytes(), str(p))
    tok = {"Z": np.zeros((2, 3), np.float32), "image": np.array([0, 0]), "patch": np.array([-1, -1]),
           "row_ids": np.array(["a"]), "n_pool": np.int64(5), "n_max": np.int64(8)}
    write_npz(p, tok)
    with pytest.raises(ArtifactError, match="appears more than once"):
        si.parse_tokens(p.read_bytes(), str(p))
    write_npz(p, {**tok, "image": np.array([0, 1])})
    with pytest.raises(ArtifactError, match=r"image: expected indices in \[0, 1\)"):
        si.parse_tokens(p.read_bytes(), str(p))
    with pytest.raises(ArtifactError, match="cannot read attached alignment tokens"):
        si.parse_tokens(b"not a zip", str(p))


def test_attachments_are_covered_by_the_signature(runs, tmp_path):
    [b0, _] = _copy_bundles(runs[2], tmp_path / "copies")
    key = tmp_path / "k"
    generate_key(key)
    sign_bundle(b0, key)
    assert open_bundle(b0).verified
    _rewrite(b0, si.TOKENS, {"Z": np.zeros((1, D_MODEL), np.float32), "image": np.array([0]),
                             "patch": np.array([-1]), "row_ids": np.array(["img-00000"]), "n_pool": np.int64(1),
                             "n_max": np.int64(1)}, tmp_path)  # manifest re-hashed: only the signature can tell
    with pytest.raises(BundleError, match=r"(?s)signature.*alignment_tokens.npz"):
        open_bundle(b0)


def test_write_bundle_refuses_attachments_outside_their_folder(tmp_path):
    f = tmp_path / "x.npz"
    f.write_bytes(b"x")
    for rel in ("figures/x.npz", "attachments/../x.npz"):
        with pytest.raises(UserError, match="attachment"):
            write_bundle(tmp_path / "b", [], {}, load_trace(), "0" * 64, 0, attachments={rel: f})


# ----------------------------------------------------------------------------- the aggregate


def test_bundles_alone_aggregate_as_the_run_folders(runs, tmp_path):
    tmp, _, built = runs
    from_runs = aggregate_runs([r for r, _, _ in built], tmp_path / "agg-runs", render=False, log=lambda m: None)
    assert from_runs.stability and not from_runs.notes
    copies = _copy_bundles(built, tmp_path / "elsewhere")
    moved = tmp_path / "gone"
    shutil.move(str(tmp), moved)  # the run folders are no longer there
    try:
        from_bundles = aggregate_runs(copies, tmp_path / "agg-bundles", render=False, log=lambda m: None)
    finally:
        shutil.move(str(moved), tmp)
    assert from_bundles.stability and from_bundles.notes == from_runs.notes
    a, b = _content(from_runs.bundle), _content(from_bundles.bundle)
    assert a == b  # same metrics, tables, summaries and figure hashes
    st = a["seeds.stability"]["metrics"]
    # planted truth: a rotated copy: raw matching poor, aligned matching exact, every class kept
    assert st["aligned_matched_similarity_mean"]["value"] == \
        pytest.approx(1.0, abs=1e-5)
    assert st["aligned_frac_partner_above_threshold"]["value"] == 1.0
    assert st["aligned_class_agreement"]["value"] == 1.0
    assert st["frac_partner_above_threshold"]["value"] < 0.5
    assert st["n_alignment_tokens"]["value"] == si.MAX_ALIGNMENT_TOKENS  # same pools: the same sample
    assert "signed inputs only" in a["seeds.stability"]["method"]


def test_a_bundle_without_attachments_gives_no_stability(runs, tmp_path):
    """An older evidence's bundle: no dictionary attached, so no seeds.stability, and the note says why."""
    [b0, b1] = _copy_bundles(runs[2], tmp_path / "copies")
    _, old = check_bundle(b1)
    bare = write_bundle(tmp_path / "old-1", list(old.items.values()), {i: b1 for i in old.items}, old.trace,
                        old.manifest["config_sha256"], 1,
                        extra={"config_sha256_without_seed": old.manifest["config_sha256_without_seed"]})
    rep = aggregate_runs([b0, bare], tmp_path / "agg", render=False, log=lambda m: None)
    assert not rep.stability
    assert any("no attached dictionary in" in n and "old-1" in n for n in rep.notes)


def test_a_copied_dictionary_is_refused(runs, tmp_path):
    """Seed 1's bundle re-assembled with seed 0's dictionary: not two trainings."""
    tmp, _, [(r0, _, _), (r1, c1, _)] = runs
    work = tmp_path / "r1"
    shutil.copytree(r1, work, ignore=shutil.ignore_patterns("bundle"))
    shutil.copyfile(r0 / "stages/ksvd/dictionary.npy", work / "stages/ksvd/dictionary.npy")
    assemble(c1, load_trace(), work, STAGES)
    with pytest.raises(BundleError, match=r"dictionary.npz and .*r1/bundle/attachments.* are identical"):
        aggregate_runs([r0, work], tmp_path / "agg", render=False, log=lambda m: None)


def test_a_bundle_without_its_attachments_is_not_current(runs, tmp_path):
    """A cached run whose bundle an older evidence assembled (no attachments) assembles it again."""
    _, _, [(r0, c0, _), _] = runs
    work = tmp_path / "r0"
    shutil.copytree(r0, work)
    _, b = check_bundle(work / "bundle")
    write_bundle(work / "bundle", list(b.items.values()), {i: work / "bundle" for i in b.items}, b.trace,
                 b.manifest["config_sha256"], 0, force=True,
                 extra={k: b.manifest[k] for k in ("project", "stages", "config_sha256_without_seed")})
    assert not bundle_is_current(work / "bundle", c0, load_trace(), STAGES)
    assemble(c0, load_trace(), work, STAGES)
    assert bundle_is_current(work / "bundle", c0, load_trace(), STAGES)
    assert (work / "bundle" / si.TOKENS).read_bytes() == (r0 / "bundle" / si.TOKENS).read_bytes()  # same bytes


def test_too_few_shared_tokens_give_no_alignment():
    """A rotation in d dimensions needs at least d shared tokens; fewer: no aligned matching, and why."""
    def tokens(n, d=8):
        return si.AlignmentTokens(Z=np.ones((n, d), np.float32), image=np.arange(n), patch=np.full(n, -1),
                                  row_ids=np.array([f"r{i}" for i in range(n)]), n_pool=n, n_max=4096)

    feats, why = si.shared_token_features([tokens(7), tokens(7)])
    assert feats is None and "fewer than the 8 dimensions" in why
    feats, why = si.shared_token_features([tokens(8), tokens(9)])
    assert why == "" and [f.shape for f in feats] == [(8, 8), (8, 8)]
