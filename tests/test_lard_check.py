"""`evidence data check` and the dataset summary; label sanity flags."""

from __future__ import annotations

import argparse
import io

import cv2
import numpy as np

from evidence.data import lard
from evidence.cli.data import add_commands, run_check
from evidence.data.check import dataset_summary, label_flags
from evidence.data.lard_csv import format_lard_csv
from evidence.data.lard_reader import load_lard

GEOM = np.array([[212.0, 100.0], [190.0, 100.0], [150.0, 250.0], [262.0, 250.0]])


def _row(image, **kw):
    row = dict(uuid="u", image=image, height=300, width=400, type="xplane", airport="LFPO",
               scenario="LFPO_07_1", runway="07", runway_in_cone="IN_ODD", lateral_path_angle=1.5)
    for nm, (x, y) in zip(lard.CORNER_NAMES, GEOM):
        row[f"x_{nm}"], row[f"y_{nm}"] = float(x), float(y)
    row.update(kw)
    return row


def _dataset(tmp_path, extra_rows=()):
    (tmp_path / "images").mkdir(parents=True, exist_ok=True)
    for i in range(4):
        cv2.imwrite(str(tmp_path / f"images/{i}.png"), np.zeros((300, 400, 3), np.uint8))
    train = [_row("images/0.png", runway="27L"), _row("images/0.png", runway="27R"),
             _row("images/1.png", type="arcgis", airport="EDDF", scenario="EDDF_25_1", runway="25C",
                  lateral_path_angle=-2.0)]
    test = [_row("images/2.png", airport="KJFK", scenario="KJFK_04_1"),
            _row("images/3.png", type="earth_studio", airport="KJFK", scenario="KJFK_04_1")] + list(extra_rows)
    (tmp_path / "metadata_s_train.csv").write_text(format_lard_csv(train))
    (tmp_path / "metadata_s_test.csv").write_text(format_lard_csv(test))
    return tmp_path


def test_summary_counts(tmp_path):
    s = dataset_summary(load_lard(_dataset(tmp_path)))
    assert s["n_images"] == 4 and s["n_runways"] == 5
    cells = {(r["domain"], r["split"]): r for r in s["by_domain_split"]}
    assert cells[("xplane", "train")]["runways"] == 2 and cells[("xplane", "train")]["L"] == 1
    assert cells[("xplane", "train")]["parallel_images"] == 1
    assert cells[("arcgis", "train")]["C"] == 1 and cells[("ges", "test")]["none"] == 1
    assert [(r["domain"], r["split"]) for r in s["by_domain_split"]] == [
        ("xplane", "train"), ("xplane", "test"), ("ges", "test"), ("arcgis", "train")]
    assert s["image_sizes"] == {"400x300": 4}
    assert s["airports"] == {"test": ["KJFK"], "train": ["EDDF", "LFPO"]}
    assert s["odd_counts"]["runway_in_cone"] == {"IN_ODD": 4}
    assert s["odd_ranges"]["arcgis"]["lateral_path_angle"] == [-2.0, -2.0, 1]


def test_check_ok_exit_0_and_prints_summary(tmp_path):
    out, err = io.StringIO(), io.StringIO()
    assert run_check(_dataset(tmp_path), out=out, err=err) == 0
    text = out.getvalue()
    assert "4 images, 5 runway rows; splits: train, test" in text
    assert "image sizes: 400x300 (4)" in text and "runway_in_cone: IN_ODD (4)" in text
    assert "OK: no problems found" in text and err.getvalue() == ""


def test_check_errors_exit_2_first_n_shown_all_counted(tmp_path):
    bad = [_row("images/missing.png"), _row("images/2.png", x_TR="x", type="unreal"), _row("../../etc.png")]
    out, err = io.StringIO(), io.StringIO()
    assert run_check(_dataset(tmp_path, bad), max_errors=2, out=out, err=err) == 2
    e = err.getvalue()
    assert "4 problems found (first 2 shown):" in e
    assert "metadata_s_test.csv, line 4, column 'image': image " in e and "missing.png' is missing" in e
    assert "metadata_s_test.csv, line 5, column 'x_TR': expected a finite number" in e
    assert "unknown type" not in e and "escapes" not in e  # beyond the first 2
    assert "3 images, " in out.getvalue()  # the summary covers the valid images (image 2 has a bad row)


def test_cli_wiring(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="evidence")
    add_commands(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["data", "check", str(_dataset(tmp_path)), "--max-errors", "3"])
    assert args.func(args) == 0
    assert "OK: no problems found" in capsys.readouterr().out
    (tmp_path / "metadata_s_val.csv").write_text(format_lard_csv([_row("images/0.png", type="msfs")]))
    args = parser.parse_args(["data", "check", str(tmp_path)])
    assert args.func(args) == 2
    assert "unknown type 'msfs'" in capsys.readouterr().err
    args = parser.parse_args(["data", "check", str(tmp_path), "--type-map", "msfs=flight_simulator"])
    assert args.func(args) == 0
    args = parser.parse_args(["data", "check", str(tmp_path / "nothing")])
    assert args.func(args) == 2 and "dataset not found" in capsys.readouterr().err
    args = parser.parse_args(["data", "synth", "--out", str(tmp_path / "s"), "--images-per-domain", "3",
                              "--seed", "0", "--size", "64by64"])
    assert args.func(args) == 2 and "--size" in capsys.readouterr().err and not (tmp_path / "s").exists()


def test_label_flags():
    f = label_flags(GEOM, 400, 300)
    assert f["inside"].all() and not f["degenerate"] and not f["self_intersecting"]
    assert not f["threshold_above_far"]
    assert abs(f["area"] - 0.5 * (22 + 112) * 150) < 1e-9  # trapezoid area
    swapped = GEOM[[0, 1, 3, 2]]  # BL and BR exchanged: the sides cross
    assert label_flags(swapped, 400, 300)["self_intersecting"]
    flipped = GEOM[[3, 2, 1, 0]]  # far and near exchanged
    assert label_flags(flipped, 400, 300)["threshold_above_far"]
    assert label_flags(np.array([[5.0, 5], [5, 5], [5, 5], [5, 5]]), 400, 300)["degenerate"]
    out = label_flags(GEOM + [200, 0], 400, 300)["inside"]
    assert list(out) == [False, True, True, False]
