"""reviews.yaml: format and writer, fingerprints and suspect reviews, reviews carried across seeds, and the
review page of `evidence review` (its HTML; the browser round trip is tests/test_review_browser.py)."""

import hashlib
import json
import re

import numpy as np
import pytest
import yaml

from evidence.analysis.seeds import dictionary_stability
from evidence.artifacts.review_table import current_reviews, read_gallery_item
from evidence.artifacts.reviews import (AWAITING, CURRENT, SUSPECT, Fingerprint, Review, ReviewsError,
                                        atom_fingerprint, dictionary_fingerprint, dump_reviews, gallery_fingerprint,
                                        load_reviews, review_state, yaml_quote)
from evidence.cli import main
from evidence.errors import UserError
from evidence.study.review_carry import TO_CONFIRM, carry_reviews, reference_matchings

from _review_bundles import ATOMS, gallery_bundle, gallery_item, panels_of, planted_dictionary

NASTY = ['plain', 'quote " and \\ backslash', "colon: hash # dash - [x] {y}", "line\nbreak\tand tab",
         "</script><script>alert(1)</script>", "ünïcödé ∑ 漢字", "emoji \U0001f600 astral", "nel\x85 ls\u2028 ps\u2029",
         "bom\ufeff", "ctrl\x01\x1b[31m", "'single' 'quotes'", "yes", "null", "2026-12-15", "&amp; <b>"]


def _fp(c: str) -> Fingerprint:
    # the gallery digest another hex digit than the dictionary one, so that a swap of the two shows
    return Fingerprint("sha256:" + c * 64, "sha256:" + format(15 - int(c, 16), "x") * 64)


# ----------------------------------------------------------------------------- format and writer


@pytest.mark.parametrize("text", NASTY)
def test_yaml_quote_reads_back_exactly(text):
    assert yaml.safe_load(f"k: {yaml_quote(text)}\n") == {"k": text}


def test_yaml_quote_escapes_only_what_it_must():
    assert yaml_quote("A. Reviewer [x] #1 ü 漢") == '"A. Reviewer [x] #1 ü 漢"'
    assert yaml_quote('a"b\\c\n\x85\u2028\U0001f600') == '"a\\"b\\\\c\\n\\u0085\\u2028\\U0001f600"'


def test_dump_and_load_round_trip(tmp_path):
    reviews = {7: Review("accepted", NASTY[1], "2026-12-15", NASTY[4], _fp("a")),
               3: Review("rejected", NASTY[6], "2026-01-02", NASTY[3], None),
               11: Review("unclear", "C", "2026-02-28", "", _fp("b"))}
    p = tmp_path / "reviews.yaml"
    p.write_text(dump_reviews(reviews), encoding="utf-8")
    assert load_reviews(p, {3, 7, 11, 12}) == reviews
    assert list(yaml.safe_load(p.read_text())) == [3, 7, 11]  # atoms ascending


@pytest.mark.parametrize("entry, message", [
    ("fingerprint: sha256:abc", "fingerprint: expected a mapping with exactly dictionary and gallery"),
    ("fingerprint: {dictionary: 'sha256:" + "a" * 64 + "'}", "fingerprint: expected a mapping with exactly"),
    ("fingerprint: {dictionary: 'sha256:" + "a" * 63 + "', gallery: 'sha256:" + "a" * 64 + "'}",
     "fingerprint.dictionary: expected sha256:<64 lowercase hex digits>"),
    ("fingerprint: {dictionary: 'sha256:" + "a" * 64 + "', gallery: 12}", "fingerprint.gallery: expected sha256"),
    ("fingerprint: {dictionary: 'sha256:" + "a" * 64 + "', gallery: 'sha256:" + "a" * 64 + "', extra: 1}",
     "fingerprint: expected a mapping with exactly"),
    ("fingerprints: {}", "unknown field\\(s\\) fingerprints"),
])
def test_bad_fingerprints_are_refused_by_name(tmp_path, entry, message):
    p = tmp_path / "bad_reviews.yaml"
    p.write_text(f"3:\n  disposition: accepted\n  reviewer: A\n  date: 2026-12-15\n  {entry}\n")
    with pytest.raises(ReviewsError, match=message) as e:
        load_reviews(p, {3})
    assert str(p) in str(e.value) and "atom 3" in str(e.value)
    assert isinstance(e.value, UserError)  # exit 2


def test_a_key_of_other_digits_is_refused_by_name(tmp_path):
    p = tmp_path / "reviews.yaml"
    p.write_text("'\u00b2':\n  disposition: accepted\n  reviewer: A\n  date: 2026-12-15\n", encoding="utf-8")
    with pytest.raises(ReviewsError, match="expected an atom id"):
        load_reviews(p, {2})


# ----------------------------------------------------------------------------- fingerprints


def test_fingerprints_against_an_independent_hash():
    D = planted_dictionary()
    j = 2
    # oracle: the documented recipe, written out with hashlib, numpy and json alone
    want_d = "sha256:" + hashlib.sha256(np.asarray(D[:, j], "<f4").tobytes()).hexdigest()
    panels = panels_of(j)
    want_g = "sha256:" + hashlib.sha256(json.dumps([list(p) for p in panels], separators=(",", ":"))
                                        .encode()).hexdigest()
    assert dictionary_fingerprint(D, j) == want_d
    assert gallery_fingerprint(panels) == want_g
    # same inputs, same fingerprint: another dtype, a copy, a big-endian copy
    assert dictionary_fingerprint(D.astype(np.float64), j) == want_d
    assert dictionary_fingerprint(D.astype(">f4").copy(), j) == want_d
    assert atom_fingerprint(D.copy(), j, list(panels)) == Fingerprint(want_d, want_g)


def test_one_changed_dictionary_column_makes_that_atom_suspect_only():
    D = planted_dictionary()
    reviews = {j: Review("accepted", "A", "2026-12-15", "", atom_fingerprint(D, j, panels_of(j))) for j in ATOMS}
    assert all(review_state(reviews[j], atom_fingerprint(D, j, panels_of(j))).state == CURRENT for j in ATOMS)
    D2 = D.copy()
    D2[:, 1] = -D2[:, 1]  # a re-fit may flip a sign: another vector, so another atom to a reviewer
    states = {j: review_state(reviews[j], atom_fingerprint(D2, j, panels_of(j))) for j in ATOMS}
    assert {j: s.state for j, s in states.items()} == {4: CURRENT, 1: SUSPECT, 2: CURRENT}
    assert states[1].changed == ("dictionary",) and states[1].text() == "suspect: dictionary vector changed"
    assert states[1].awaiting and not states[4].awaiting


def test_a_changed_gallery_or_a_missing_fingerprint_is_suspect():
    D = planted_dictionary()
    now = atom_fingerprint(D, 4, panels_of(4))
    moved = [(r, p, v * 1.001) for r, p, v in panels_of(4)]  # the codes re-fit: other coefficients
    st = review_state(Review("accepted", "A", "2026-12-15", "", now), atom_fingerprint(D, 4, moved))
    assert (st.state, st.changed, st.text()) == (SUSPECT, ("gallery",), "suspect: gallery changed")
    st = review_state(Review("accepted", "A", "2026-12-15", ""), now)
    assert (st.state, st.changed, st.text()) == (SUSPECT, ("fingerprint",), "suspect: no fingerprint recorded")
    assert review_state(None, now).state == AWAITING


def test_the_gallery_item_tables_read_back(tmp_path):
    D = planted_dictionary()
    prints = {j: atom_fingerprint(D, j, panels_of(j)) for j in ATOMS}
    reviews = {4: Review("rejected", "R", "2026-12-15", "sky", prints[4]), 1: Review("accepted", "R", "2026-12-15",
                                                                                       "", None)}
    item, _ = gallery_item(tmp_path, D, reviews)
    shown = read_gallery_item(item, "x")
    assert [a.atom for a in shown] == ATOMS and [a.current for a in shown] == [prints[j] for j in ATOMS]
    assert [a.state.state for a in shown] == [CURRENT, SUSPECT, AWAITING]
    assert current_reviews(shown) == {4: reviews[4]}


# ----------------------------------------------------------------------------- across seeds


def _permuted(D, perm, flip, seed=5):
    """Seed b's dictionary: atom i of D is atom perm[i] of the result (sign flipped where flip)."""
    out = np.empty_like(D)
    out[:, perm] = D * np.where(flip, -1, 1)
    return out


def test_reviews_carry_to_the_planted_partner_and_not_to_an_unmatched_atom():
    D = planted_dictionary(K=6)
    perm = np.array([3, 0, 5, 1, 4, 2])
    Db = _permuted(D, perm, np.array([0, 1, 0, 0, 1, 0], bool))
    Db[:, perm[2]] = planted_dictionary(seed=9, K=1)[:, 0]  # atom 2 has no true partner in seed 11
    reviews = {j: Review(d, "A", "2026-12-15", "", None) for j, d in ((1, "accepted"), (2, "rejected"),
                                                                      (4, "unclear"))}
    stab = dictionary_stability([D, Db])
    carried = carry_reviews(reviews, reference_matchings(stab, [10, 11], D.shape[1]), 0.9)
    by = {(c.atom, c.seed): c for c in carried}
    assert set(by) == {(1, 11), (2, 11), (4, 11)}
    assert by[1, 11].carried and by[1, 11].partner == 0 and by[1, 11].status == TO_CONFIRM
    assert by[4, 11].carried and by[4, 11].partner == 4 and by[4, 11].similarity == pytest.approx(1, abs=1e-6)
    assert by[1, 11].review.disposition == "accepted"
    assert not by[2, 11].carried and by[2, 11].status.startswith("not carried")


def test_carry_with_a_planted_matching_and_a_larger_reference():
    r = {0: Review("accepted", "A", "2026-12-15", "", None), 2: Review("rejected", "A", "2026-12-15", "", None)}
    # a matching given directly: the carry does not care where it came from
    got = carry_reviews(r, {7: (np.array([5, -1, 1]), np.array([0.95, 0.0, 0.4]))}, 0.9)
    assert [(c.atom, c.partner, c.carried) for c in got] == [(0, 5, True), (2, 1, False)]
    # the reference dictionary has more atoms than the other: the pair's matching is inverted
    D = planted_dictionary(K=5)
    Db = D[:, [3, 0, 4]].copy()  # seed b keeps atoms 3, 0, 4 of the reference
    m = reference_matchings(dictionary_stability([D, Db]), [1, 2], D.shape[1])
    partner, sim = m[2]
    assert partner.tolist() == [1, -1, -1, 0, 2] and sim[[0, 3, 4]] == pytest.approx(1)
    got = carry_reviews(r, m, 0.9)
    assert [(c.atom, c.partner, c.carried, c.status) for c in got] == [
        (0, 1, True, TO_CONFIRM), (2, None, False, "not carried: no matched atom")]
    with pytest.raises(ValueError, match="covers atoms 0..2"):
        carry_reviews({9: r[0]}, {7: (np.array([5, -1, 1]), np.zeros(3))}, 0.9)


def _with_stability_inputs(root, run):
    """Bundle ``root`` written again with the stability inputs of run folder ``run`` attached."""
    from evidence.artifacts.stability_inputs import MANIFEST_FIELD, write_stability_inputs
    from evidence.bundle.store import read_bundle, write_bundle

    b = read_bundle(root)
    files, field = write_stability_inputs(run, ["ksvd"], run / "work")
    return write_bundle(root, list(b.items.values()), {i: root for i in b.items}, b.trace,
                        b.manifest["config_sha256"], b.manifest["seed"], force=True,
                        extra={MANIFEST_FIELD: field}, attachments=files)


def test_the_stability_item_carries_the_reference_seeds_reviews(tmp_path):
    from evidence.artifacts.dictionary import write_dictionary
    from evidence.study.review_carry import CARRIED_TABLE
    from evidence.study.sources import Source
    from evidence.study.stability import stability_item
    from evidence.bundle.store import read_bundle

    D = planted_dictionary(K=6)
    Db = _permuted(D, np.array([5, 4, 3, 2, 1, 0]), np.zeros(6, bool))
    prints = {j: atom_fingerprint(D, j, panels_of(j)) for j in ATOMS}
    reviews = {4: Review("accepted", "A", "2026-12-15", "", prints[4]),
               1: Review("rejected", "A", "2026-12-15", "", None)}  # suspect: does not carry
    sources = []
    for seed, Dk in ((3, D), (8, Db)):
        run = tmp_path / f"seed-{seed}"
        root, _ = gallery_bundle(run, Dk, reviews if seed == 3 else {}, name="bundle", seed=seed)
        write_dictionary(run / "stages" / "ksvd", Dk, np.zeros(0, np.int64))
        root = _with_stability_inputs(root, run)  # the dictionary travels in the bundle
        sources.append(Source(root, read_bundle(root), run))
    notes = []
    from conftest import PROV

    item = stability_item(sources, [], tmp_path / "staging", dict(PROV), notes)
    m = {k: v["value"] for k, v in item["metrics"].items()}
    assert (m["n_reviews_reference"], m["n_reviews_carried"], m["n_reviews_not_carried"]) == (1, 1, 0)
    (t,) = [t for t in item["tables"] if t["title"] == CARRIED_TABLE]
    assert t["rows"] == [[4, "accepted", "A", "2026-12-15", 8, 1, pytest.approx(1.0), TO_CONFIRM]]
    assert "to confirm" in item["summary"]


# ----------------------------------------------------------------------------- the review page


def test_review_page_is_self_contained_and_escapes_the_bundle(tmp_path, capsys):
    D = planted_dictionary()
    root, prints = gallery_bundle(tmp_path, D, {1: Review("accepted", "A </script><img src=x>", "2026-12-15",
                                                          "c", None)})
    out = tmp_path / "review.html"
    assert main(["review", str(root), "--out", str(out)]) == 0
    html = out.read_text()
    assert "Content-Security-Policy" in html and "default-src &#39;none&#39;" in html
    assert html.count("</script>") == 2  # the JSON block's and the script's own: nothing from the bundle
    assert "<img src=x>" not in html and "\\u003c/script\\u003e" in html
    no_data = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", html)
    assert not re.search(r"(https?|ftp|wss?):|//[a-z]", no_data, re.I)  # no URL: nothing to fetch
    assert all(p.dictionary in html and p.gallery in html for p in prints.values())
    assert html.count('<img src="data:image/png;base64,') == len(ATOMS)
    assert "suspect: no fingerprint recorded" in html
    # refused: an existing file without --force, a path inside the bundle, a bundle that does not verify
    assert main(["review", str(root), "--out", str(out)]) == 2
    assert main(["review", str(root), "--out", str(out), "--force"]) == 0
    assert main(["review", str(root), "--out", str(root / "review.html")]) == 2
    (root / "items" / "gallery.atoms.json").write_text((root / "items" / "gallery.atoms.json").read_text()
                                                       .replace('"A ', '"B '))
    assert main(["review", str(root), "--out", str(tmp_path / "r2.html")]) == 2
    assert "does not verify" in capsys.readouterr().err and not (tmp_path / "r2.html").exists()


def test_review_page_needs_a_gallery_item(tmp_path, capsys):
    from conftest import bundle_from, make_item

    root = bundle_from(tmp_path, [make_item("ksvd.fit", {"variance_explained": 0.5})])
    assert main(["review", str(root), "--out", str(tmp_path / "r.html")]) == 2
    assert "no gallery.atoms item" in capsys.readouterr().err


# ----------------------------------------------------------------------------- the gallery stage


def test_the_gallery_stage_binds_each_review_to_its_atom(tmp_path, one_thread):
    """Reviews written with the stage's own fingerprints are current; a re-fit of one atom makes it suspect."""
    import shutil

    import _tiny_pipeline as tp
    from evidence.artifacts.dictionary import read_dictionary, write_dictionary
    from evidence.artifacts.review_table import GALLERY_ITEM
    from test_runner_gallery import _run

    pipe = tp.build(tmp_path / "pipe")
    dirs = dict(pipe["dirs"])
    atoms = [5, 2, 11]
    _, item = _run(tmp_path / "a", dirs, {"atoms": atoms, "reviews": ""})
    assert item["id"] == GALLERY_ITEM
    now = {a.atom: a.current for a in read_gallery_item(item, "first run")}
    D = read_dictionary(dirs["ksvd"])
    assert all(now[j].dictionary == dictionary_fingerprint(D, j) for j in atoms)  # the ksvd stage's columns
    p = tmp_path / "reviews.yaml"
    p.write_text(dump_reviews({j: Review("accepted", "A", "2026-12-15", "", now[j]) for j in atoms}))
    _, item = _run(tmp_path / "b", dirs, {"atoms": atoms, "reviews": str(p)})
    m = {k: v["value"] for k, v in item["metrics"].items()}
    assert (m["n_reviewed"], m["n_accepted"], m["n_suspect"], m["n_awaiting_review"]) == (3, 3, 0, 0)
    # a re-fit that changes atom 2 only: its review turns suspect, the others stay current
    ksvd = tmp_path / "ksvd2"
    shutil.copytree(dirs["ksvd"], ksvd)
    D2 = D.copy()
    D2[:, 2] = -D2[:, 2]
    write_dictionary(ksvd, D2, np.load(ksvd / "holdout_images.npy"))
    _, item = _run(tmp_path / "c", {**dirs, "ksvd": ksvd}, {"atoms": atoms, "reviews": str(p)})
    m = {k: v["value"] for k, v in item["metrics"].items()}
    assert (m["n_reviewed"], m["n_suspect"], m["n_awaiting_review"]) == (2, 1, 1)
    rows = {r[0]: r for r in item["tables"][0]["rows"]}
    assert rows[2][-1] == "suspect: dictionary vector changed" and rows[5][-1] == rows[11][-1] == "current"
    assert "atom 2 (dictionary vector changed)" in item["summary"]
    (fig,) = [f for f in item["figures"] if f["path"].endswith("gallery_atom_00002.png")]
    assert "suspect: dictionary vector changed" in fig["caption"] and "awaits review again" in fig["caption"]


@pytest.mark.parametrize("case", ["short row", "null score", "string atom", "short fingerprint row", "number comment"])
def test_a_malformed_gallery_table_is_refused_by_name(case):
    """A gallery item's review tables with a wrong row (as `review --no-verify` may read) give a BundleError
    naming the item and the row, never a crash."""
    from evidence.artifacts.review_table import (FINGERPRINT_COLUMNS, FINGERPRINT_TABLE, REVIEW_COLUMNS, REVIEW_TABLE,
                                                 read_gallery_item)
    from evidence.errors import BundleError

    fp = ["sha256:" + "0" * 64, "sha256:" + "1" * 64]
    row = [3, "contentful", 1.0, 1, "accepted", "a", "2026-01-01", "c", "current"]
    frow = [3, *fp, None, None]
    if case == "short row":
        row = row[:-1]
    elif case == "null score":
        row[2] = None
    elif case == "string atom":
        row[0] = frow[0] = "x"
    elif case == "short fingerprint row":
        frow = [3, fp[0]]
    else:
        row[7] = 5
    item = {"tables": [{"title": REVIEW_TABLE, "columns": list(REVIEW_COLUMNS), "rows": [row]},
                       {"title": FINGERPRINT_TABLE, "columns": list(FINGERPRINT_COLUMNS), "rows": [frow]}]}
    with pytest.raises(BundleError, match="gallery.atoms.json: table"):
        read_gallery_item(item, "B/items/gallery.atoms.json")
