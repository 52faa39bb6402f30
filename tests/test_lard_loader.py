"""LARD v1 / LARDv2 loader: formats, corner order, grouping, and every malformed-input message."""

from __future__ import annotations

import base64
from pathlib import Path

import cv2
import numpy as np
import pytest

from evidence.data import lard
from evidence.data.lard import LardFormatError
from evidence.data.lard_csv import format_lard_csv
from evidence.data.lard_reader import load_lard
from evidence.errors import UserError

# a perspective runway: far edge (TR, TL) high and narrow, threshold (BL, BR) low and wide
GEOM = np.array([[212.5, 101.0], [190.25, 99.0], [150.0, 251.5], [262.0, 249.0]])  # TR TL BL BR


def _img(path: Path, w=400, h=300, value=90):
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.full((h, w, 3), value, np.uint8)
    img[0, 0] = (0, 0, 255)  # BGR red marker
    assert cv2.imwrite(str(path), img)
    return path


def _v2_row(image, corners=GEOM, **kw):
    row = dict(uuid="u", image=image, height=300, width=400, type="xplane", airport="LFPO",
               scenario="LFPO_07_10", runway="07")
    for name, (x, y) in zip(lard.CORNER_NAMES, corners):
        row[f"x_{name}"], row[f"y_{name}"] = float(x), float(y)
    row.update(kw)
    return row


def _v1_row(image, corners=GEOM, **kw):
    pts = sorted(map(tuple, corners), key=lambda p: (p[1], p[0]))  # reading order A..D
    row = dict(image=image, height=300, width=400, type="earth_studio", airport="LFPO",
               scenario="LFPO_07_10", runway="07")
    for name, (x, y) in zip("ABCD", pts):
        row[f"x_{name}"], row[f"y_{name}"] = float(x), float(y)
    row.update(kw)
    return row


def _write(path: Path, rows, columns=lard.V2_COLUMNS, delimiter=";"):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(format_lard_csv(rows, columns, delimiter))
    return path


def _problems(path, **kw):
    ds = load_lard(path, on_error="collect", **kw)
    return [str(p) for p in ds.problems], ds


# ----------------------------------------------------------------------------- formats


def test_v1_and_v2_rows_of_the_same_runway_give_the_same_geometric_corners(tmp_path):
    _img(tmp_path / "v2/images/a.png")
    _img(tmp_path / "v1/images/a.png")
    _write(tmp_path / "v2/metadata_x_train.csv", [_v2_row("images/a.png")])
    _write(tmp_path / "v1/lard_v1.csv", [_v1_row("images/a.png")], lard.V1_COLUMNS)
    a = load_lard(tmp_path / "v2").samples[0].target.corners
    b = load_lard(tmp_path / "v1").samples[0].target.corners
    np.testing.assert_array_equal(a, GEOM)
    np.testing.assert_array_equal(b, GEOM)


def test_reading_to_geometric_is_order_invariant():
    rng = np.random.default_rng(0)
    for _ in range(20):
        perm = rng.permutation(4)
        np.testing.assert_array_equal(lard.reading_to_geometric(GEOM[perm]), GEOM)


def test_comma_separated_split_from_name_and_v1_single_csv_split(tmp_path):
    _img(tmp_path / "d/images/a.png")
    _img(tmp_path / "d/images/b.png")
    _write(tmp_path / "d/metadata_synth_train.csv", [_v2_row("images/a.png")], delimiter=",")
    _write(tmp_path / "d/metadata_synth_test.csv", [_v2_row("images/b.png", type="arcgis")])
    ds = load_lard(tmp_path / "d")
    assert [(s.split, s.domain) for s in ds.samples] == [("test", "arcgis"), ("train", "xplane")]
    assert ds.splits == ["train", "test"]
    assert ds.samples[1].width == 400 and ds.samples[1].height == 300  # from the PNG header
    # a single CSV path with a metadata name keeps its split; v1 dir gets default_split
    assert load_lard(tmp_path / "d/metadata_synth_test.csv").samples[0].split == "test"
    _img(tmp_path / "v1/images/a.png")
    _write(tmp_path / "v1/LARD_train_LFPO.csv", [_v1_row("images/a.png")], lard.V1_COLUMNS)
    assert load_lard(tmp_path / "v1").samples[0].split == "all"
    s = load_lard(tmp_path / "v1", default_split="train").samples[0]
    assert (s.split, s.domain) == ("train", "ges")


def test_parallel_runways_grouped_target_first_and_row_ids(tmp_path):
    _img(tmp_path / "images/a.png")
    _img(tmp_path / "images/b.png")
    rows = [_v2_row("images/a.png", runway="27L"), _v2_row("images/b.png", runway="09"),
            _v2_row("images/a.png", runway="27R", corners=GEOM + [80, 0])]
    _write(tmp_path / "metadata_s_val.csv", rows)
    ds = load_lard(tmp_path)
    assert len(ds.samples) == 2
    a, b = ds.samples
    assert [r.designator for r in a.runways] == ["27L", "27R"] and a.cue == "L" and b.cue == ""
    assert a.sample_id == "metadata_s_val:2" and a.runways[1].row_id == "metadata_s_val:4"
    np.testing.assert_array_equal(a.runways[1].corners, GEOM + [80, 0])
    assert ds.samples[0].split == "val"


def test_image_as_bytes_in_the_image_column(tmp_path):
    png = cv2.imencode(".png", np.full((30, 40, 3), 5, np.uint8))[1].tobytes()
    uri = "data:image/png;base64," + base64.b64encode(png).decode()
    _write(tmp_path / "metadata_b_test.csv", [_v2_row(uri, width=40, height=30)])
    s = load_lard(tmp_path).samples[0]
    assert s.image == png and (s.width, s.height) == (40, 30)
    assert lard.read_image(s).shape == (30, 40, 3)


def test_type_mapping_and_extra_domains(tmp_path):
    for i, t in enumerate(["earth_studio", "real", "flight_simulator", "bingmaps"]):
        _img(tmp_path / f"images/{i}.png")
    rows = [_v2_row(f"images/{i}.png", type=t)
            for i, t in enumerate(["earth_studio", "real", "flight_simulator", "bingmaps"])]
    _write(tmp_path / "metadata_m_test.csv", rows)
    assert [s.domain for s in load_lard(tmp_path).samples] == ["ges", "real", "flight_simulator", "bingmaps"]
    _write(tmp_path / "metadata_m_test.csv", [_v2_row("images/0.png", type="msfs")])
    with pytest.raises(LardFormatError, match="unknown type 'msfs'"):
        load_lard(tmp_path)
    assert load_lard(tmp_path, type_map={"msfs": "flight_simulator"}).samples[0].domain == "flight_simulator"


def test_image_read_is_rgb(tmp_path):
    _img(tmp_path / "images/a.png")
    _write(tmp_path / "metadata_s_train.csv", [_v2_row("images/a.png")])
    px = lard.read_image(load_lard(tmp_path).samples[0])
    assert tuple(px[0, 0]) == (255, 0, 0) and tuple(px[1, 1]) == (90, 90, 90)


def test_image_size_from_jpeg_header():
    jpg = cv2.imencode(".jpg", np.zeros((37, 53, 3), np.uint8))[1].tobytes()
    assert lard.image_size_from_header(jpg) == (53, 37)
    assert lard.image_size_from_header(b"GIF89a....") is None


# ----------------------------------------------------------------------------- malformed input


def test_missing_required_columns_named(tmp_path):
    cols = [c for c in lard.V2_COLUMNS if c not in ("type", "y_BL")]
    _write(tmp_path / "metadata_s_train.csv", [_v2_row("images/a.png")], cols)
    msgs, _ = _problems(tmp_path)
    assert any("metadata_s_train.csv, line 1: missing required column(s) type" in m for m in msgs)
    assert any("missing corner column(s) y_BL" in m for m in msgs)


@pytest.mark.parametrize("value, shown", [("abc", "'abc'"), ("nan", "'nan'"), ("", "empty"), ("inf", "'inf'")])
def test_bad_corner_named_with_file_line_column(tmp_path, value, shown):
    _img(tmp_path / "images/a.png")
    rows = [_v2_row("images/a.png"), _v2_row("images/a.png", runway="07R", x_BR=value)]
    _write(tmp_path / "metadata_s_train.csv", rows)
    msgs, ds = _problems(tmp_path)
    assert msgs == [f"metadata_s_train.csv, line 3, column 'x_BR': expected a finite number (pixels), got {shown}"]
    assert ds.samples == []  # the image with a bad row is left out


def test_missing_and_unreadable_images(tmp_path):
    (tmp_path / "images").mkdir()
    (tmp_path / "images/bad.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    (tmp_path / "images/trunc.png").write_bytes(_img(tmp_path / "x.png").read_bytes()[:60])
    rows = [_v2_row("images/none.png"), _v2_row("images/bad.png"), _v2_row("images/trunc.png")]
    _write(tmp_path / "metadata_s_train.csv", rows)
    msgs, _ = _problems(tmp_path)
    assert msgs[0].startswith("metadata_s_train.csv, line 2, column 'image': image ")
    assert msgs[0].endswith("none.png' is missing")
    assert "line 3, column 'image'" in msgs[1] and "unreadable" in msgs[1]
    # the truncated PNG has a valid header but no IEND chunk: caught without decoding too
    assert len(msgs) == 3 and "line 4, column 'image'" in msgs[2] and "truncated" in msgs[2]
    msgs, _ = _problems(tmp_path, verify="decode")
    assert len(msgs) == 3 and "line 4, column 'image'" in msgs[2] and "unreadable" in msgs[2]


def test_path_escaping_the_root_and_absolute_path(tmp_path):
    _img(tmp_path / "outside.png")
    _img(tmp_path / "d/images/a.png")
    rows = [_v2_row("../outside.png"), _v2_row(str(tmp_path / "outside.png")), _v2_row("images/a.png")]
    _write(tmp_path / "d/metadata_s_train.csv", rows)
    msgs, ds = _problems(tmp_path / "d")
    assert msgs[0].startswith("metadata_s_train.csv, line 2, column 'image': path '../outside.png' "
                              "escapes the dataset root")
    assert "line 3, column 'image'" in msgs[1] and "is absolute" in msgs[1]
    assert len(ds.samples) == 1


def test_unknown_type_named(tmp_path):
    _img(tmp_path / "images/a.png")
    _write(tmp_path / "metadata_s_train.csv", [_v2_row("images/a.png", type="unreal")])
    msgs, _ = _problems(tmp_path)
    assert len(msgs) == 1
    assert msgs[0].startswith("metadata_s_train.csv, line 2, column 'type': unknown type 'unreal'; expected one of")


def test_size_mismatch_and_inconsistent_rows_of_one_image(tmp_path):
    _img(tmp_path / "images/a.png")
    _img(tmp_path / "images/b.png")
    rows = [_v2_row("images/a.png", width=640),
            _v2_row("images/b.png"), _v2_row("images/b.png", type="arcgis", runway="07R")]
    _write(tmp_path / "metadata_s_train.csv", rows)
    msgs, ds = _problems(tmp_path)
    assert msgs == ["metadata_s_train.csv, line 2, column 'width': 640 in the CSV but the image is 400 px",
                    "metadata_s_train.csv, line 4, column 'type': 'arcgis' differs from 'xplane' on line 3 "
                    "for the same image"]
    assert ds.samples == []


def test_wrong_cell_count_and_raise_mode_message(tmp_path):
    _img(tmp_path / "images/a.png")
    p = _write(tmp_path / "metadata_s_train.csv", [_v2_row("images/a.png")])
    p.write_text(p.read_text() + "only;three;cells\n")
    with pytest.raises(LardFormatError) as e:
        load_lard(tmp_path)
    assert "metadata_s_train.csv, line 3: 3 cells, expected 34" in str(e.value)
    assert isinstance(e.value, UserError)


def test_not_a_dataset(tmp_path):
    with pytest.raises(UserError, match="dataset not found"):
        load_lard(tmp_path / "nope")
    (tmp_path / "a.csv").write_text("x\n")
    (tmp_path / "b.csv").write_text("x\n")
    with pytest.raises(UserError, match="none named metadata_<source>_<split>.csv"):
        load_lard(tmp_path)


def test_crlf_line_endings_and_quoted_cells(tmp_path):
    _img(tmp_path / "images/a b;c.png")
    text = format_lard_csv([_v2_row("images/a b;c.png", weather="rain;\nfog")]).replace("\n", "\r\n")
    (tmp_path / "metadata_s_train.csv").write_bytes(text.encode())
    s = load_lard(tmp_path).samples[0]
    assert s.image.name == "a b;c.png" and s.meta["weather"] == "rain;\r\nfog"
    np.testing.assert_array_equal(s.target.corners, GEOM)
