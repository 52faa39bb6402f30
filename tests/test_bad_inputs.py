"""Hostile but realistic inputs: every one exits 2 with a message naming the file, never 3.

The last tests are a seeded sweep of byte flips and truncations of a valid config, policy,
item and manifest: the CLI must answer 0, 1 or 2 (never a traceback) and write nothing but
the output it was asked for.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import bundle_from, make_item, svg_figure
from evidence.cli import main
from evidence.data import lard
from evidence.data.lard_csv import format_lard_csv
from evidence.errors import UserError

REPO = Path(__file__).resolve().parents[1]
GEOM = np.array([[212.0, 100.0], [190.0, 100.0], [150.0, 250.0], [262.0, 250.0]])
POLICY = "checks:\n  - metric: ksvd.fit.variance_explained\n    '>=': 0.9\n    source: test\n"


def _cli(capsys, *argv) -> tuple[int, str]:
    """Run the CLI in-process; (exit code, stderr)."""
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def _refused(capsys, named, *argv) -> str:
    """The command exits 2 and its message names ``named`` (a path); returns stderr."""
    rc, err = _cli(capsys, *argv)
    assert rc == 2, err
    assert "Traceback" not in err and str(named) in err, err
    return err


def _bundle(tmp_path, name="bundle"):
    stage = tmp_path / f"{name}-stage"
    fig = svg_figure(stage, "fit.svg", "fit")
    return bundle_from(tmp_path, [
        make_item("ksvd.fit", {"variance_explained": 0.95}, claims=["CLM-DICT"], objectives=["EXP-03"],
                  figures=[fig], tables=[{"title": "t", "columns": ["a", "b"], "rows": [[1, "x"], [2, "y"]]}]),
        make_item("reliance.split", {"content_share": 0.9}, claims=["CLM-REL"], objectives=["HF-01"]),
    ], figure_dir=stage, name=name)


def _row(image, **kw):
    row = dict(uuid="u", image=image, height=300, width=400, type="xplane", airport="LFPO",
               scenario="LFPO_07_1", runway="07", runway_in_cone="IN_ODD")
    for nm, (x, y) in zip(lard.CORNER_NAMES, GEOM):
        row[f"x_{nm}"], row[f"y_{nm}"] = float(x), float(y)
    row.update(kw)
    return row


def _lard(root: Path, n=4) -> Path:
    """A valid LARDv2 dataset of ``n`` images split train / test."""
    (root / "images").mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(n):
        cv2.imwrite(str(root / f"images/{i}.png"), np.full((300, 400, 3), 60 + i, np.uint8))
        rows.append(_row(f"images/{i}.png", airport=f"A{i % 2}", scenario=f"A{i % 2}_1"))
    (root / "metadata_s_train.csv").write_text(format_lard_csv(rows[: n // 2]))
    (root / "metadata_s_test.csv").write_text(format_lard_csv(rows[n // 2:]))
    return root


# ----------------------------------------------------------------------------- undecodable text


def test_non_utf8_config_policy_and_item_are_named(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_bytes(b"run:\n  seed: 0\nproject:\n  title: caf\xe9\n")
    err = _refused(capsys, cfg, "config", cfg)
    assert "line 4" in err and "UTF-8" in err
    claims = tmp_path / "claims.yaml"
    claims.write_bytes(b"claims: caf\xe9\n")
    cfg.write_text("trace:\n  claims: claims.yaml\n")
    assert "UTF-8" in _refused(capsys, claims, "config", cfg)

    root = _bundle(tmp_path)
    pol = tmp_path / "p.yaml"
    pol.write_bytes(POLICY.encode().replace(b"test", b"t\xffst"))
    assert "UTF-8" in _refused(capsys, pol, "gate", root, "--policy", pol, "--junit", tmp_path / "j.xml")

    item = root / "items" / "ksvd.fit.json"
    item.write_bytes(item.read_bytes().replace(b'"title"', b'"ti\xfftle"', 1))
    assert "UTF-8" in _refused(capsys, item, "gate", root, "--no-verify", "--junit", tmp_path / "j.xml")


def test_deep_nesting_is_refused_not_a_recursion_error(tmp_path, capsys):
    root = _bundle(tmp_path)
    item = root / "items" / "ksvd.fit.json"
    item.write_text("[" * 5000 + "]" * 5000)
    assert "nested too deeply" in _refused(capsys, item, "gate", root, "--no-verify",
                                           "--junit", tmp_path / "j.xml")
    manifest = root / "manifest.json"
    manifest.write_text('{"files": ' + "[" * 100000 + "]" * 100000 + "}")
    _refused(capsys, manifest, "verify", root)

    cfg = tmp_path / "deep.yaml"
    cfg.write_text("project: " + "[" * 5000 + "]" * 5000 + "\n")
    assert "nested too deeply" in _refused(capsys, cfg, "config", cfg)
    pol = tmp_path / "deep-policy.yaml"
    pol.write_text("checks: " + "[" * 5000 + "]" * 5000 + "\n")
    _refused(capsys, pol, "gate", _bundle(tmp_path, "b2"), "--policy", pol, "--junit", tmp_path / "j.xml")


def test_json_depth_is_exact_and_ignores_brackets_in_strings():
    from evidence.fsutil import json_text_depth

    def depth(o):  # the oracle: recursion over the parsed value
        if isinstance(o, dict):
            return 1 + max(map(depth, o.values()), default=0)
        if isinstance(o, list):
            return 1 + max(map(depth, o), default=0)
        return 0

    rng = random.Random(3)

    def gen(d):
        if d == 0 or rng.random() < 0.3:
            return rng.choice([1, "[[", "]}\\\"{", None, "é]", "\\\\"])
        if rng.random() < 0.5:
            return [gen(d - 1) for _ in range(rng.randint(0, 3))]
        return {f"k{i}[": gen(d - 1) for i in range(rng.randint(0, 3))}

    for _ in range(500):
        o = gen(9)
        assert json_text_depth(json.dumps(o, ensure_ascii=rng.random() < 0.5).encode()) == depth(o), o


# ----------------------------------------------------------------------------- images and datasets


@pytest.mark.parametrize("content", [b"", b"\x89PNG\r\n\x1a\n" + b"\0" * 40, b"GIF89a not an image"],
                         ids=["zero-byte", "png-magic-only", "junk"])
def test_undecodable_image_in_data_check(tmp_path, capsys, content):
    root = _lard(tmp_path / "ds")
    bad = root / "images" / "1.png"
    bad.write_bytes(content)
    rc, err = _cli(capsys, "data", "check", root)
    assert rc == 2 and str(bad) in err and "Traceback" not in err, err
    rc, err = _cli(capsys, "data", "check", root, "--header-only")
    assert rc == 2 and str(bad) in err and "Traceback" not in err, err


def test_truncated_image_in_run_is_named(tmp_path, capsys):
    root = _lard(tmp_path / "ds")
    bad = root / "images" / "2.png"
    bad.write_bytes(bad.read_bytes()[:60])  # the header still gives the size; the pixels are gone
    cfg = tmp_path / "c.yaml"
    cfg.write_text("run:\n  stages: [data]\n  device: cpu\n"
                   "data:\n  source: lard\n  path: ds\n  crop_size: 56\n  patch: 14\n  samples_per_domain: 1\n")
    _refused(capsys, bad, "run", cfg, "--out", tmp_path / "out", "--no-render", "--quiet")


def test_unbalanced_quote_is_reported_where_it_opens(tmp_path, capsys):
    root = _lard(tmp_path / "ds", n=40)
    csv = root / "metadata_s_train.csv"
    lines = csv.read_text().splitlines()
    lines[4] = lines[4].replace(";A1;", ';"A1;', 1)  # line 5 of the file
    csv.write_text("\n".join(lines) + "\n")
    rc, err = _cli(capsys, "data", "check", root)
    assert rc == 2 and "line 5, column 'airport': unbalanced quote" in err, err
    # closed again by a stray quote further down: the swallowed rows are still reported at line 5
    lines[16] = lines[16].replace(";A1;", ';A"1;', 1)  # line 17
    csv.write_text("\n".join(lines) + "\n")
    rc, err = _cli(capsys, "data", "check", root)
    assert rc == 2 and "line 5, column 'airport': unbalanced quote" in err and "to line 17" in err, err


def test_a_quoted_line_break_inside_a_cell_is_still_valid(tmp_path, capsys):
    root = _lard(tmp_path / "ds")
    rows = [_row("images/0.png", weather="rain;\nfog"), _row("images/1.png", airport="A1")]
    (root / "metadata_s_train.csv").write_text(format_lard_csv(rows))
    rc, err = _cli(capsys, "data", "check", root)
    assert rc == 0, err


def test_data_synth_rejects_a_negative_seed(tmp_path, capsys):
    out = tmp_path / "synth"
    err = _refused(capsys, "--seed", "data", "synth", "--out", out, "--images-per-domain", 3, "--seed", -1)
    assert "-1" in err and not out.exists()


# ----------------------------------------------------------------------------- output paths


def test_outputs_of_the_wrong_kind(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("run:\n  stages: [provenance]\n")
    a_file = tmp_path / "file.txt"
    a_file.write_text("keep me")
    _refused(capsys, a_file, "run", cfg, "--out", a_file, "--no-render")
    _refused(capsys, a_file, "run", cfg, "--out", a_file / "sub", "--no-render")
    _refused(capsys, a_file, "train", cfg, "--out", a_file)
    _refused(capsys, a_file, "data", "synth", "--out", a_file, "--images-per-domain", 3, "--seed", 0)
    assert a_file.read_text() == "keep me"

    root = _bundle(tmp_path)
    a_dir = tmp_path / "adir"
    a_dir.mkdir()
    _refused(capsys, a_dir, "gate", root, "--junit", a_dir)
    _refused(capsys, a_dir, "pack", root, "--out", a_dir)
    assert list(a_dir.iterdir()) == []


def test_gate_overwrites_only_its_own_junit_unless_forced(tmp_path, capsys):
    root = _bundle(tmp_path)
    pol = tmp_path / "p.yaml"
    pol.write_text(POLICY)
    other = tmp_path / "results.xml"
    other.write_text("<?xml version='1.0'?>\n<testsuites name=\"pytest\"><testsuite/></testsuites>\n")
    before = other.read_bytes()
    err = _refused(capsys, other, "gate", root, "--policy", pol, "--junit", other)
    assert "--force" in err and other.read_bytes() == before
    assert _cli(capsys, "gate", root, "--policy", pol, "--junit", other, "--force")[0] == 0
    assert b'name="evidence.gate"' in other.read_bytes()
    # a previous gate's report is replaced without --force
    assert _cli(capsys, "gate", root, "--policy", pol, "--junit", other)[0] == 0
    # the default BUNDLE/junit.xml follows the same rule
    assert _cli(capsys, "gate", root, "--policy", pol)[0] == 0
    assert _cli(capsys, "gate", root, "--policy", pol)[0] == 0
    (root / "junit.xml").write_text("not a report")
    _refused(capsys, root / "junit.xml", "gate", root, "--policy", pol)


# ----------------------------------------------------------------------------- config limits and plan


@pytest.mark.parametrize("yaml_text, key, limit", [
    ("data:\n  images_per_domain: 1.0e+23\n", "data.images_per_domain", "100000"),
    ("data:\n  images_per_domain: 1e23\n", "data.images_per_domain", "100000"),
    ("ksvd:\n  n_atoms: 100000000000\n", "ksvd.n_atoms", "65536"),
    ("data:\n  synth_size: [100000, 512]\n", "data.synth_size[0]", "8192"),
    ("training:\n  epochs: 10000000\n", "training.epochs", "100000"),
    ("training:\n  batch_size: 1000000000\n", "training.batch_size", "65536"),
    ("model:\n  embed_dim: 1000000\n", "model.embed_dim", "8192"),
    ("model:\n  depth: 100000\n", "model.depth", "128"),
    ("data:\n  crop_size: 1000000\n", "data.crop_size", "2048"),
    ("embeddings:\n  batch_size: 100000000\n", "embeddings.batch_size", "65536"),
    ("run:\n  seed: 100000000000000000000\n", "run.seed", "4294967295"),
])
def test_values_that_cannot_be_meant_fail_with_the_limit_named(tmp_path, capsys, yaml_text, key, limit):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml_text)
    err = _refused(capsys, cfg, "config", cfg)
    assert f"{key}: expected" in err and f"<= {limit}" in err, err
    if "1e23" in yaml_text:
        assert "a string, not a number" in err


@pytest.mark.parametrize("yaml_text, expected", [
    ("run:\n  stages: [provenance, dat]\n", "unknown runner 'dat'"),
    ("run:\n  stages: [training, data]\n", "'training' needs ['data'] earlier"),
    ("run:\n  stages: [provenance, provenance]\n", "'provenance' is listed twice"),
    ("run:\n  stages: [data]\ndata:\n  source: lard\n  path: no/such/dataset\n", "no/such/dataset"),
    ("run:\n  stages: [data, training]\nmodel:\n  pretrained: missing.pth\n", "missing.pth"),
    ("run:\n  stages: [data, training]\ntraining:\n  checkpoint: gone.pt\n", "gone.pt"),
    ("trace:\n  claims: no-claims.yaml\n", "no-claims.yaml"),
])
def test_config_catches_what_run_would_reject(tmp_path, capsys, yaml_text, expected):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml_text)
    assert expected in _refused(capsys, cfg, "config", cfg)


def test_corrupt_checkpoint_message_gives_no_unsafe_advice(tmp_path):
    from evidence.model import load_trained
    from evidence.model.vit import read_state_dict

    import torch

    good = tmp_path / "good.pt"
    torch.save({"model": {"w": torch.zeros(2)}, "model_config": {}}, good)
    cases = {"random.pt": os.urandom(512), "empty.pt": b"", "truncated.pt": good.read_bytes()[:200]}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        for load in (load_trained, read_state_dict):
            with pytest.raises(UserError) as e:
                load(tmp_path / name)
            msg = str(e.value)
            assert str(tmp_path / name) in msg and "weights_only=False" not in msg
            assert "weights_only` set to `False" not in msg and "trusted source" not in msg


# ----------------------------------------------------------------------------- signals


def test_sigterm_is_an_interrupt_with_the_resume_hint(tmp_path):
    script = textwrap.dedent("""
        import sys, time
        import evidence.cli as cli
        import evidence.cli.run as run_commands

        def slow(a):
            print("ready", flush=True)
            time.sleep(60)
            return 0

        run_commands._cmd_runners = slow
        sys.exit(cli.main(["runners"]))
    """)
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, cwd=tmp_path)
    try:
        assert p.stdout.readline().strip() == "ready"
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "interrupted; run the same command again to resume" in err


def test_main_restores_the_sigterm_handler(capsys):
    before = signal.getsignal(signal.SIGTERM)
    assert main(["runners"]) == 0
    assert signal.getsignal(signal.SIGTERM) is before


# ----------------------------------------------------------------------------- fuzz-style sweep


def _tree(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _mutants(data: bytes, rng: random.Random, n: int):
    """``n`` damaged copies of ``data``: 1-4 random byte flips, or a truncation."""
    for _ in range(n):
        if rng.random() < 0.3:
            yield data[: rng.randrange(len(data))]
        else:
            b = bytearray(data)
            for _ in range(rng.randint(1, 4)):
                b[rng.randrange(len(b))] = rng.randrange(256)
            yield bytes(b)


def _sweep(capsys, work: Path, target: Path, commands, allowed, n: int, seed: int):
    """Damage ``target`` n times; each command exits 0/1/2 and writes only ``allowed`` paths."""
    original = target.read_bytes()
    rng = random.Random(seed)
    codes = set()
    for i, data in enumerate(_mutants(original, rng, n)):
        target.write_bytes(data)
        for argv in commands:
            for p in allowed:
                if p.is_file():
                    p.unlink()
            before = _tree(work)
            rc, err = _cli(capsys, *argv)
            assert rc in (0, 1, 2) and "Traceback" not in err, (i, argv, data[:200], err)
            codes.add(rc)
            after = _tree(work)
            changed = {k for k in set(before) | set(after) if before.get(k) != after.get(k)}
            assert changed <= {str(p.relative_to(work)) for p in allowed}, (i, argv, changed)
    target.write_bytes(original)
    return codes


def test_sweep_config(tmp_path, capsys):
    cfg = tmp_path / "demo.yaml"
    cfg.write_bytes((REPO / "configs" / "demo.yaml").read_bytes())
    assert _cli(capsys, "config", cfg)[0] == 0
    codes = _sweep(capsys, tmp_path, cfg, [("config", cfg)], [], n=150, seed=1)
    assert 2 in codes and len(codes) >= 2, codes  # the damage reaches more than one outcome


def test_sweep_policy(tmp_path, capsys):
    root = _bundle(tmp_path)
    pol = tmp_path / "policy.yaml"
    pol.write_text(POLICY + "  - metric: reliance.split.content_share\n    '>=': 0.5\n    severity: warning\n")
    junit = tmp_path / "out" / "junit.xml"
    assert _cli(capsys, "gate", root, "--policy", pol, "--junit", junit)[0] == 0
    codes = _sweep(capsys, tmp_path, pol, [("gate", root, "--policy", pol, "--junit", junit)], [junit], n=100, seed=2)
    assert 2 in codes and len(codes) >= 2, codes  # the damage reaches more than one outcome


@pytest.mark.parametrize("target, seed", [("items/ksvd.fit.json", 3), ("manifest.json", 4),
                                          ("trace/claims.yaml", 5)])
def test_sweep_bundle_file(tmp_path, capsys, target, seed):
    root = _bundle(tmp_path)
    junit, tar = tmp_path / "out" / "junit.xml", tmp_path / "out" / "b.tar.gz"
    commands = [("verify", root), ("gate", root, "--junit", junit),
                ("gate", root, "--no-verify", "--junit", junit), ("pack", root, "--out", tar)]
    codes = _sweep(capsys, tmp_path, root / target, commands, [junit, tar], n=60, seed=seed)
    assert 2 in codes and len(codes) >= 2, codes  # the damage reaches more than one outcome


@pytest.mark.parametrize("target, seed", [("metadata_s_train.csv", 6), ("images/1.png", 7)])
def test_sweep_dataset_file(tmp_path, capsys, target, seed):
    root = _lard(tmp_path / "ds", n=8)
    commands = [("data", "check", root), ("data", "check", root, "--header-only")]
    codes = _sweep(capsys, tmp_path, root / target, commands, [], n=60, seed=seed)
    assert codes == {0, 2}, codes  # a flip in a free-text cell is harmless; most are problems


def test_a_dead_dataloader_worker_after_a_signal_is_an_interruption(capsys, monkeypatch):
    """SIGTERM to the process group kills DataLoader workers too; torch then raises a
    RuntimeError about the dead worker, which must still read as an interruption (130)."""
    import evidence.cli.run as run_commands

    def dies(a):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise RuntimeError("DataLoader worker (pid 123) is killed by signal: Terminated.")

    monkeypatch.setattr(run_commands, "_cmd_runners", dies)
    assert main(["runners"]) == 130
    assert "run the same command again to resume" in capsys.readouterr().err

    def bug(a):
        raise RuntimeError("an ordinary bug")

    monkeypatch.setattr(run_commands, "_cmd_runners", bug)
    assert main(["runners"]) == 3
