"""evidence summary (text and --md) and the example CI files in docs/ci/."""

import re
from pathlib import Path

import pytest
import yaml

from conftest import bundle_from, make_item
from evidence.cli import main

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    """CLM-DICT fails (0.5 < 0.9), CLM-CS warns (0.5 < 0.8, warning), CLM-REL passes, the rest not evidenced."""
    tmp = tmp_path_factory.mktemp("summary")
    items = [make_item("ksvd.fit", {"variance_explained": 0.5}, claims=["CLM-DICT"], objectives=["EXP-03"]),
             make_item("content_style.split", {"stable_fraction": 0.5}, claims=["CLM-CS"], objectives=["HF-01"]),
             make_item("reliance.split", {"content_share": 0.8, "content_share_p": 0.001}, claims=["CLM-REL"],
                       objectives=["HF-01"]),
             make_item("ablation.reliance", {"rel_mae_content": 0.05, "rel_mae_style": 0.5, "content_only_percentile": 0.0,
                                             "style_only_percentile": 100.0}, claims=["CLM-REL"], objectives=["HF-01"]),
             make_item("ablation.atoms", {"effect_spearman_with_score": 0.8, "effect_top_atom_ci_low": 0.5,
                                          "effect_median_random_px": 0.01}, claims=["CLM-REL"], objectives=["HF-01"])]
    root = bundle_from(tmp, items)
    assert main(["render", str(root), "--no-pdf"]) == 0
    return root


def _run(capsys, *args):
    capsys.readouterr()
    rc = main(["summary", *map(str, args)])
    return rc, capsys.readouterr().out


def _section(md: str, head: str) -> str:
    m = re.search(rf"### {head}\n(.*?)(\n### |\Z)", md, re.S)
    return m.group(1) if m else ""


def test_markdown_verdicts_failing_and_warning_checks(bundle, capsys):
    rc, md = _run(capsys, bundle, "--md")
    assert rc == 0
    rows = {m.group(1): m.group(2) for m in re.finditer(r"^\| \[(CLM-[A-Z]+)\]\([^)]*\) \| [^|]* \| ([A-Z ]+) \|",
                                                         md, re.M)}
    assert rows["CLM-DICT"] == "FAIL" and rows["CLM-CS"] == "WARN" and rows["CLM-REL"] == "PASS"
    assert rows["CLM-KP"] == "NOT EVIDENCED"
    failing, warnings = _section(md, "Failing checks"), _section(md, "Warnings")
    assert re.search(r"\| `ksvd\.fit\.variance_explained` \| 0\.5 \| >= 0\.9 \|", failing)
    assert re.search(r"\| `content_style\.split\.stable_fraction` \| 0\.5 \| >= 0\.8 \|", warnings)
    assert "reliance.split.content_share" not in failing + warnings  # a passing check is not listed
    assert "`training.accuracy.median_ratio_to_baseline` | missing |" in failing  # not evidenced counts as failing


def test_every_link_lands_on_a_dossier_section(bundle, capsys):
    _, md = _run(capsys, bundle, "--md")
    ids = set(re.findall(r'\bid="([^"]+)"', (bundle / "dossier.html").read_text()))
    anchors = re.findall(r"\]\(dossier\.html#([^)]+)\)", md)
    assert len(set(anchors)) >= 9  # one per claim of the default claims
    assert set(anchors) <= ids, set(anchors) - ids
    _, md = _run(capsys, bundle, "--md", "--dossier-url", "https://ci.example/job/1/dossier.html")
    assert "](https://ci.example/job/1/dossier.html#claim-clm-dict)" in md


def test_plain_text(bundle, capsys):
    rc, text = _run(capsys, bundle)
    assert rc == 0 and "|" not in text and "](" not in text
    assert re.search(r"CLM-DICT\s+FAIL", text) and "overall FAIL" in text
    assert "ksvd.fit.variance_explained = 0.5, >= 0.9 required by CLM-DICT (paper (VE > 0.90)): NOT met" in text
    assert "unsigned" in text


def test_summary_refuses_an_unverified_bundle_unless_asked(bundle, tmp_path, capsys):
    import shutil

    copy = tmp_path / "b"
    shutil.copytree(bundle, copy)
    (copy / "trace" / "claims.yaml").write_text((copy / "trace" / "claims.yaml").read_text() + "\n")
    assert _run(capsys, copy, "--md")[0] == 2
    rc, md = _run(capsys, copy, "--md", "--no-verify")
    assert rc == 0 and "UNVERIFIED" in md


def _load(name):
    return yaml.safe_load((REPO / "docs" / "ci" / name).read_text())


def test_github_actions_workflow_parses_and_does_the_steps():
    wf = _load("github-actions.yml")
    assert "on" in wf or True in wf  # YAML 1.1 reads the bare key `on` as true
    (job,) = wf["jobs"].values()
    runs = "\n".join(s.get("run", "") for s in job["steps"])
    for cmd in ("evidence run", "evidence gate", "evidence summary", "--md", "GITHUB_STEP_SUMMARY", "gh pr comment"):
        assert cmd in runs, cmd
    upload = next(s for s in job["steps"] if str(s.get("uses", "")).startswith("actions/upload-artifact"))
    paths = upload["with"]["path"]
    assert "junit.xml" in paths and "dossier.pdf" in paths and "dossier.html" in paths
    # the summary is posted when the gate fails too
    assert all(s.get("if") == "always()" for s in job["steps"] if "evidence summary" in s.get("run", ""))


def test_gitlab_job_parses_and_does_the_steps():
    ci = _load("gitlab-ci.yml")
    job = ci["evidence"]
    script = "\n".join(job["script"])
    for cmd in ("evidence run", "evidence gate", "evidence summary", "--md", "merge_requests"):
        assert cmd in script, cmd
    assert job["artifacts"]["reports"]["junit"].endswith("junit.xml")
    assert job["artifacts"]["when"] == "always"
    assert any(p.endswith("dossier.pdf") for p in job["artifacts"]["paths"])
