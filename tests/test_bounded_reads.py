"""Hostile inputs are checked before memory is spent on them (issue 20).

Images: the PNG / JPEG header is read first and an image over the pixel cap, with a
broken header, empty or truncated is refused by name (exit 2) without decoding it (the
tests make ``cv2.imdecode`` fail if it is called on such bytes). Archives: an ``.npz``
with extra or missing members, or a member whose declared size or ``.npy`` header does
not add up, is refused before anything is loaded. PDFs: attachments decompress under one
budget, refused by name past it; a file pypdf cannot parse exits 2. Devices: ``--device
cuda`` without CUDA is said to be that, before any checkpoint is read. Checkpoints: a
pickled object is refused without the advice to unpickle it anyway.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import os
import struct
import zipfile
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from evidence.artifacts.npzio import read_npz, write_npz
from evidence.cli import main
from evidence.data import imageio, lard
from evidence.data.lard_csv import format_lard_csv
from evidence.data.lard_reader import load_lard
from evidence.errors import ArtifactError, UserError

GEOM = np.array([[212.0, 100.0], [190.0, 100.0], [150.0, 250.0], [262.0, 250.0]])


def _cli(capsys, *argv) -> tuple[int, str]:
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _png_claiming(w: int, h: int) -> bytes:
    """A well-formed PNG (signature, IHDR, a tiny IDAT, IEND) whose IHDR says ``w`` x ``h`` RGB."""
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (imageio.PNG_SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(b"\0" * 64))
            + _chunk(b"IEND", b""))


def _png(h=300, w=400, value=60) -> bytes:
    return cv2.imencode(".png", np.full((h, w, 3), value, np.uint8))[1].tobytes()


def _jpeg(h=300, w=400) -> bytes:
    img = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    return cv2.imencode(".jpg", img)[1].tobytes()


def _row(image, **kw):
    row = dict(uuid="u", image=image, height=300, width=400, type="xplane", airport="LFPO",
               scenario="LFPO_07_1", runway="07", runway_in_cone="IN_ODD")
    for nm, (x, y) in zip(lard.CORNER_NAMES, GEOM):
        row[f"x_{nm}"], row[f"y_{nm}"] = float(x), float(y)
    row.update(kw)
    return row


def _lard(root: Path, images: dict[str, bytes]) -> Path:
    """A LARDv2 dataset (one train CSV) of ``images`` (relative path -> bytes, or a ``data:`` cell)."""
    rows = []
    for i, (rel, data) in enumerate(images.items()):
        if rel.startswith("data:"):
            rows.append(_row(rel, airport="A0", scenario="A0_1", uuid=f"u{i}"))
            continue
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(data)
        rows.append(_row(rel, airport="A0", scenario="A0_1", uuid=f"u{i}"))
    root.mkdir(parents=True, exist_ok=True)
    (root / "metadata_s_train.csv").write_text(format_lard_csv(rows))
    return root


@pytest.fixture
def no_decode_of(monkeypatch):
    """``no_decode_of(data)``: from now on ``cv2.imdecode`` fails the test when given ``data``."""
    forbidden: list[bytes] = []
    real = cv2.imdecode

    def guarded(buf, flags):
        if bytes(np.asarray(buf, dtype=np.uint8)) in forbidden:
            pytest.fail("cv2.imdecode was called on an image that should have been refused from its header")
        return real(buf, flags)

    monkeypatch.setattr(cv2, "imdecode", guarded)
    return forbidden.append


# ----------------------------------------------------------------------------- images


def test_crafted_png_header_parses_and_round_trips():
    big = _png_claiming(30000, 30000)
    assert imageio.parse_header(big).pixels == 900_000_000
    assert lard.image_size_from_header(big) == (30000, 30000)  # the loader's name still works
    small = _png(30, 40)
    h = imageio.check_image_bytes(small, "x")
    assert (h.format, h.width, h.height) == ("PNG", 40, 30)
    assert imageio.decode_image_bytes(small, "x").shape == (30, 40, 3)
    h = imageio.check_image_bytes(_jpeg(37, 53), "y")
    assert (h.format, h.width, h.height) == ("JPEG", 53, 37)


@pytest.mark.parametrize("header_only", [False, True], ids=["decode", "header-only"])
def test_data_check_refuses_an_oversized_png_without_decoding_it(tmp_path, capsys, no_decode_of, header_only):
    big = _png_claiming(30000, 30000)
    no_decode_of(big)
    root = _lard(tmp_path / "ds", {"images/ok.png": _png(), "images/big.png": big})
    rc, err = _cli(capsys, "data", "check", root, *(["--header-only"] if header_only else []))
    assert rc == 2 and "Traceback" not in err, err
    line = next(ln for ln in err.splitlines() if "big.png" in ln)
    assert str(root / "images" / "big.png") in line and "30000 x 30000" in line and "megapixels" in line
    assert "line 3, column 'image'" in line
    assert "ok.png" not in err  # the good image passes


def test_data_check_refuses_oversized_inline_image_bytes(tmp_path, capsys, no_decode_of):
    big = _png_claiming(20000, 20000)
    no_decode_of(big)
    uri = "data:image/png;base64," + base64.b64encode(big).decode()
    root = _lard(tmp_path / "ds", {uri: b""})
    rc, err = _cli(capsys, "data", "check", root)
    assert rc == 2 and "Traceback" not in err, err
    assert "metadata_s_train.csv, line 2, column 'image'" in err and "20000 x 20000" in err


def test_the_cap_is_the_named_constant(tmp_path, monkeypatch):
    ok = _png(30, 40)
    monkeypatch.setattr(imageio, "MAX_IMAGE_PIXELS", 40 * 30 - 1)
    with pytest.raises(UserError, match=r"x\.png: PNG header says 40 x 30 px .*MAX_IMAGE_PIXELS"):
        imageio.check_image_bytes(ok, "x.png")
    monkeypatch.setattr(imageio, "MAX_IMAGE_PIXELS", 40 * 30)
    assert imageio.check_image_bytes(ok, "x.png").pixels == 1200


@pytest.mark.parametrize("case, message", [
    ("empty", "empty (0 bytes)"),
    ("png-truncated", "truncated"),
    ("jpeg-truncated", "truncated"),
    ("png-zero-width", "invalid size 0 x 300"),
    ("png-no-ihdr", "PNG header is damaged"),
    ("bmp", "not a PNG or JPEG"),
])
def test_data_check_names_empty_truncated_and_invalid_images(tmp_path, capsys, case, message):
    png, jpg = _png(), _jpeg()
    data = {"empty": b"", "png-truncated": png[:len(png) // 2], "jpeg-truncated": jpg[:len(jpg) // 2],
            "png-zero-width": _png_claiming(0, 300), "png-no-ihdr": png[:8] + b"\0" * 40,
            "bmp": cv2.imencode(".bmp", np.zeros((300, 400, 3), np.uint8))[1].tobytes()}[case]
    root = _lard(tmp_path / "ds", {"images/ok.png": png, "images/bad.img": data})
    for extra in ([], ["--header-only"]):
        rc, err = _cli(capsys, "data", "check", root, *extra)
        assert rc == 2 and "Traceback" not in err, err
        line = next(ln for ln in err.splitlines() if "bad.img" in ln)
        assert str(root / "images" / "bad.img") in line and message in line, line


def test_a_truncated_jpeg_is_refused_by_name(tmp_path, no_decode_of):
    jpg = _jpeg()
    cut = jpg[:len(jpg) * 2 // 3]
    no_decode_of(cut)  # refused from its missing end-of-image marker, whatever libjpeg would make of it
    (tmp_path / "cut.jpg").write_bytes(cut)
    with pytest.raises(UserError, match=r"cut\.jpg: JPEG image \(400 x 300 px\) is truncated"):
        imageio.read_image_file(tmp_path / "cut.jpg")


def test_big_app_segments_and_trailing_bytes_are_still_read(tmp_path):
    """A JPEG frame header past the first 64 KiB, and bytes after a PNG's IEND, are not false alarms."""
    jpg = _jpeg(30, 40)
    com = b"\xff\xfe" + struct.pack(">H", 60002) + b"c" * 60000
    padded = jpg[:2] + com * 3 + jpg[2:]
    (tmp_path / "a.jpg").write_bytes(padded)
    assert imageio.check_image_file(tmp_path / "a.jpg").width == 40
    assert imageio.read_image_file(tmp_path / "a.jpg").shape == (30, 40, 3)
    (tmp_path / "b.png").write_bytes(_png(30, 40) + b"\0" * 300_000)
    assert imageio.check_image_file(tmp_path / "b.png").height == 30


def test_reading_a_sample_checks_its_header_first(tmp_path, no_decode_of):
    big = _png_claiming(30000, 30000)
    no_decode_of(big)
    root = _lard(tmp_path / "ds", {"images/big.png": big})
    sample = load_lard(root, verify="none").samples[0]  # nothing checked at load time
    with pytest.raises(UserError, match=r"big\.png: PNG header says 30000 x 30000 px.*metadata_s_train:2"):
        lard.read_image(sample)
    sample = lard.Sample(**{**sample.__dict__, "image": big})
    with pytest.raises(UserError, match=r"<bytes of metadata_s_train:2>: PNG header says 30000 x 30000"):
        lard.read_image(sample)
    assert lard.decode_image(big) is None


def _monitor(tmp_path, checkpoint: Path | None = None, dictionary: Path | None = None) -> Path:
    def sha(p):
        return hashlib.sha256(p.read_bytes()).hexdigest() if p is not None else "0" * 64

    doc = {"format": "evidence-ooms-monitor", "format_version": 1, "model_checkpoint_sha256": sha(checkpoint),
           "dictionary_sha256": sha(dictionary), "k": 1, "n_atoms": 2, "coder": "mp", "atoms": [0],
           "beta": [1.0], "b": -1.0, "retention": 0.95, "threshold": 0.5, "lambda": 0.1,
           "lambda_per_sample": 0.01, "input": {"normalization": "imagenet", "cue_patch": 0}}
    path = tmp_path / "monitor.json"
    path.write_text(json.dumps(doc))
    return path


def test_monitor_score_refuses_an_oversized_image_before_anything_else(tmp_path, capsys, no_decode_of):
    big = _png_claiming(30000, 30000)
    no_decode_of(big)
    (tmp_path / "big.png").write_bytes(big)
    (tmp_path / "ok.png").write_bytes(_png(42, 42))
    rc, err = _cli(capsys, "monitor", "score", "--monitor", _monitor(tmp_path), "--checkpoint",
                   tmp_path / "absent.pt", tmp_path / "ok.png", tmp_path / "big.png")
    assert rc == 2 and "Traceback" not in err, err
    assert str(tmp_path / "big.png") in err and "30000 x 30000" in err and "absent.pt" not in err
    (tmp_path / "empty.png").write_bytes(b"")
    rc, err = _cli(capsys, "monitor", "score", "--monitor", _monitor(tmp_path), "--checkpoint",
                   tmp_path / "absent.pt", tmp_path / "empty.png")
    assert rc == 2 and str(tmp_path / "empty.png") in err and "empty (0 bytes)" in err


# ----------------------------------------------------------------------------- npz archives


KEYS = ("a", "b")


@pytest.fixture
def no_np_load(monkeypatch):
    def refuse(*a, **k):
        pytest.fail("np.load was called on an archive that should have been refused from its listing")

    monkeypatch.setattr(np, "load", refuse)


def test_read_npz_round_trip(tmp_path):
    write_npz(tmp_path / "x.npz", {"a": np.arange(5), "b": np.array(["u", "v"])})
    d = read_npz(tmp_path / "x.npz", "test arrays", KEYS, "test")
    assert d["a"].tolist() == list(range(5)) and d["b"].tolist() == ["u", "v"]
    np.savez_compressed(tmp_path / "c.npz", a=np.zeros(1000), b=np.ones(3))  # deflated members are fine too
    assert read_npz(tmp_path / "c.npz", "test arrays", KEYS, "test")["a"].shape == (1000,)


def test_read_npz_refuses_an_extra_or_missing_member_before_loading(tmp_path, no_np_load):
    write_npz(tmp_path / "x.npz", {"a": np.arange(5), "b": np.arange(2), "huge": np.zeros(10)})
    with pytest.raises(ArtifactError, match=r"x\.npz: test arrays: unexpected member\(s\) huge\.npy"):
        read_npz(tmp_path / "x.npz", "test arrays", KEYS, "test")
    write_npz(tmp_path / "y.npz", {"a": np.arange(5)})
    with pytest.raises(ArtifactError, match=r"y\.npz: test arrays: missing array\(s\) b"):
        read_npz(tmp_path / "y.npz", "test arrays", KEYS, "test")
    with zipfile.ZipFile(tmp_path / "z.npz", "w") as zf:
        zf.writestr("a.npy", b"x")
        zf.writestr("b.npy", b"x")
        zf.writestr("notes.txt", b"hello")
    with pytest.raises(ArtifactError, match=r"unexpected member\(s\) notes\.txt"):
        read_npz(tmp_path / "z.npz", "test arrays", KEYS, "test")


def _npy_header(shape, dtype="<f8") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": dtype, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def test_read_npz_refuses_a_npy_header_with_an_enormous_shape(tmp_path, no_np_load):
    with zipfile.ZipFile(tmp_path / "x.npz", "w") as zf:
        zf.writestr("a.npy", _npy_header((10**6, 10**6)) + b"\0" * 64)  # claims 8 TB, holds 64 bytes
        zf.writestr("b.npy", _npy_header((1,)) + b"\0" * 8)
    with pytest.raises(ArtifactError, match=r"x\.npz: test arrays: member a\.npy: its \.npy header says shape "
                                            r"\[1000000, 1000000\] of float64 \(8000000000000 bytes\), but the "
                                            r"member holds 64 bytes"):
        read_npz(tmp_path / "x.npz", "test arrays", KEYS, "test")
    with zipfile.ZipFile(tmp_path / "o.npz", "w") as zf:
        zf.writestr("a.npy", _npy_header((1,), "|O") + b"\0" * 8)
        zf.writestr("b.npy", _npy_header((1,)) + b"\0" * 8)
    with pytest.raises(ArtifactError, match=r"member a\.npy: dtype object holds Python objects"):
        read_npz(tmp_path / "o.npz", "test arrays", KEYS, "test")


def _patch_sizes(path: Path, member: str, uncompressed: int) -> None:
    """Make the zip's local and central headers of ``member`` declare ``uncompressed`` bytes."""
    raw = bytearray(path.read_bytes())
    name = member.encode()
    for sig, off in ((b"PK\x03\x04", 22), (b"PK\x01\x02", 24)):
        i = raw.find(sig)
        while i != -1:
            n = struct.unpack("<H", raw[i + (26 if sig == b"PK\x03\x04" else 28):][:2])[0]
            start = i + (30 if sig == b"PK\x03\x04" else 46)
            if raw[start:start + n] == name:
                raw[i + off:i + off + 4] = struct.pack("<I", uncompressed)
            i = raw.find(sig, i + 4)
    path.write_bytes(bytes(raw))


@pytest.mark.parametrize("compression, message", [
    (zipfile.ZIP_STORED, "stored, but declares 2147483648 bytes uncompressed"),
    (zipfile.ZIP_DEFLATED, "declares 2147483648 bytes from"),
])
def test_read_npz_refuses_a_member_whose_zip_header_lies(tmp_path, no_np_load, compression, message):
    path = tmp_path / "x.npz"
    with zipfile.ZipFile(path, "w", compression=compression) as zf:
        for k in KEYS:
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.zeros(4))
            zf.writestr(f"{k}.npy", buf.getvalue())
    _patch_sizes(path, "a.npy", 2**31)
    assert zipfile.ZipFile(path).getinfo("a.npy").file_size == 2**31
    with pytest.raises(ArtifactError, match=rf"x\.npz: test arrays: member a\.npy: {message}"):
        read_npz(path, "test arrays", KEYS, "test")


def test_read_npz_refuses_a_member_over_the_size_limit(tmp_path, monkeypatch):
    from evidence.artifacts import npzio

    write_npz(tmp_path / "x.npz", {"a": np.zeros(100), "b": np.zeros(1)})
    monkeypatch.setattr(npzio, "MAX_NPZ_MEMBER_BYTES", 500)
    with pytest.raises(ArtifactError, match=r"member a\.npy: declares \d+ bytes, over the limit of 500 bytes"):
        read_npz(tmp_path / "x.npz", "test arrays", KEYS, "test")


# ----------------------------------------------------------------------------- PDF attachments


def _pdf_with(path: Path, attachments: dict[str, bytes | int]) -> Path:
    """A pypdf-built PDF; an int value is that many zero bytes, stored flate-compressed (a bomb)."""
    import pypdf
    from pypdf.generic import NameObject

    w = pypdf.PdfWriter()
    w.add_blank_page(100, 100)
    for name, content in attachments.items():
        if isinstance(content, bytes):
            w.add_attachment(name, content)
            continue
        stream = w.add_attachment(name, b"x").pdf_object["/EF"]["/F"].get_object()
        co, chunk = zlib.compressobj(9), b"\0" * 2**20
        data = b"".join(co.compress(chunk) for _ in range(content // len(chunk))) + co.flush()
        stream[NameObject("/Filter")] = NameObject("/FlateDecode")
        stream.set_data(data)  # the stream's bytes are the compressed ones; pypdf inflates them on reading
    with open(path, "wb") as f:
        w.write(f)
    return path


def test_verify_pdf_stops_a_deflate_bomb_at_the_limit_and_names_it(tmp_path, capsys, monkeypatch):
    from evidence.render import pdfa

    pdf = _pdf_with(tmp_path / "bomb.pdf", {"manifest.json": b"{}", "items/big.json": 64 * 2**20})
    assert pdf.stat().st_size < 200_000
    with pytest.raises(UserError, match=r"bomb\.pdf: attachment 'items/big\.json' refused: decoding it reached a "
                                        r"limit .* 1048576 bytes together"):
        pdfa.verify_pdf(pdf, None, max_bytes=2**20)
    att, _ = pdfa.read_pdf_evidence(pdf, max_bytes=65 * 2**20)  # under a larger limit it is read
    assert len(att["items/big.json"][0]) == 64 * 2**20
    monkeypatch.setattr(pdfa, "MAX_ATTACHMENT_BYTES", 2**20)  # the CLI uses the module's limit
    rc, err = _cli(capsys, "verify", pdf)
    assert rc == 2 and "Traceback" not in err and str(pdf) in err and "items/big.json" in err, err


def test_verify_pdf_budget_is_for_all_attachments_together(tmp_path):
    from evidence.render import pdfa

    pdf = _pdf_with(tmp_path / "two.pdf", {"a.bin": os.urandom(600_000), "b.bin": os.urandom(600_000)})
    with pytest.raises(UserError, match=r"two\.pdf: attachment 'b\.bin' is 600000 bytes, more than the 448576 "
                                        r"left of the 1048576"):
        pdfa.read_pdf_evidence(pdf, max_bytes=2**20)
    assert set(pdfa.read_pdf_evidence(pdf, max_bytes=2 * 2**20)[0]) == {"a.bin", "b.bin"}


@pytest.mark.parametrize("case", ["garbage", "empty", "truncated", "header-only"])
def test_verify_a_malformed_pdf_exits_2_naming_it(tmp_path, capsys, case):
    good = _pdf_with(tmp_path / "good.pdf", {"manifest.json": b"{}"}).read_bytes()
    data = {"garbage": os.urandom(4096), "empty": b"", "truncated": good[:len(good) // 2],
            "header-only": b"%PDF-1.7\n"}[case]
    path = tmp_path / "bad.pdf"
    path.write_bytes(data)
    rc, err = _cli(capsys, "verify", path)
    assert rc == 2 and "Traceback" not in err and str(path) in err and "not a readable PDF" in err, err


# ----------------------------------------------------------------------------- devices


def test_cuda_without_cuda_is_a_device_error(monkeypatch):
    from evidence.devices import resolve_device

    assert resolve_device("cpu", "--device") == "cpu"
    monkeypatch.setattr(torch.version, "cuda", None)
    with pytest.raises(UserError) as e:
        resolve_device("cuda", "--device")
    assert str(e.value).startswith(f"--device cuda: CUDA is not available in this torch build "
                                   f"(torch {torch.__version__}, CPU only); use --device cpu or auto")
    with pytest.raises(UserError, match=r"^run\.device: 'cuda': CUDA is not available.*set run\.device to cpu"):
        resolve_device("cuda")
    monkeypatch.setattr(torch.version, "cuda", "12.4")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto", "--device") == "cpu"
    with pytest.raises(UserError, match=r"^--device cuda:0: torch .* is built with CUDA 12\.4 but sees no CUDA"):
        resolve_device("cuda:0", "--device")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert resolve_device("cuda:0", "--device") == "cuda:0" and resolve_device("auto") == "cuda"
    with pytest.raises(UserError, match=r"^--device cuda:3: torch sees 1 CUDA device\(s\) \(cuda:0 to cuda:0\)"):
        resolve_device("cuda:3", "--device")
    with pytest.raises(UserError, match=r"^--device gpu: expected auto, cpu, cuda or cuda:N"):
        resolve_device("gpu", "--device")


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_monitor_score_device_cuda_blames_cuda_not_the_checkpoint(tmp_path, capsys):
    ckpt = tmp_path / "model.pt"
    torch.save({"model": {"w": torch.zeros(2)}, "model_config": {}}, ckpt)
    (tmp_path / "x.png").write_bytes(_png(42, 42))
    rc, err = _cli(capsys, "monitor", "score", "--monitor", _monitor(tmp_path, ckpt), "--checkpoint", ckpt,
                   "--device", "cuda", tmp_path / "x.png")
    assert rc == 2 and "Traceback" not in err, err
    assert "--device cuda: CUDA is not available in this torch build" in err and "use --device cpu or auto" in err
    assert "checkpoint" not in err


# ----------------------------------------------------------------------------- pickled checkpoints


class Payload:
    """A custom class: pickled, it can only be rebuilt by running code (the weights-only reader refuses)."""

    def __init__(self):
        self.x = 1


class Runs:
    def __reduce__(self):
        return (os.getcwd, ())


def _no_unsafe_advice(msg: str) -> None:
    for advice in ("weights_only=False", "weights_only` set to `False", "trusted source", "safe_globals",
                   "arbitrary code"):
        assert advice not in msg, msg


@pytest.mark.parametrize("obj, named", [(Payload(), "Payload"), (Runs(), "getcwd")], ids=["class", "reduce"])
def test_a_pickled_checkpoint_is_refused_with_how_to_save_a_plain_one(tmp_path, obj, named):
    from evidence.model import load_trained
    from evidence.model.vit import load_error_reason, read_state_dict

    path = tmp_path / "pickled.pt"
    torch.save({"model": {"w": torch.zeros(2)}, "model_config": {}, "extra": obj}, path)
    with pytest.raises(UserError) as e:
        read_state_dict(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: it holds pickled Python objects (") and named in msg
    assert "which evidence refuses to execute" in msg and "torch.save(model.state_dict(), path)" in msg
    _no_unsafe_advice(msg)
    with pytest.raises(UserError) as e:
        load_trained(path)
    msg = str(e.value)
    assert "refuses to execute" in msg and "'model': model.state_dict(), 'model_config': model_config" in msg
    _no_unsafe_advice(msg)
    try:  # the training loop's resume message uses the same reason
        torch.load(path, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - whatever torch raises
        reason = load_error_reason(exc)
    assert "pickled Python objects" in reason
    _no_unsafe_advice(reason)


def test_a_damaged_checkpoint_is_not_called_pickled_objects(tmp_path):
    from evidence.model.vit import read_state_dict

    for name, data in {"random.pt": os.urandom(512), "text.pt": b"hello\n" * 20}.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(UserError, match=rf"{name}: not a readable torch checkpoint") as e:
            read_state_dict(tmp_path / name)
        assert "pickled Python objects" not in str(e.value)
        _no_unsafe_advice(str(e.value))


def test_monitor_score_with_a_pickled_checkpoint_exits_2_without_unsafe_advice(tmp_path, capsys):
    ckpt, dic = tmp_path / "model.pt", tmp_path / "dictionary.npy"
    torch.save({"model": {}, "model_config": {}, "obj": Payload()}, ckpt)
    np.save(dic, np.eye(2, dtype=np.float32))
    (tmp_path / "x.png").write_bytes(_png(42, 42))
    rc, err = _cli(capsys, "monitor", "score", "--monitor", _monitor(tmp_path, ckpt, dic), "--checkpoint", ckpt,
                   "--dictionary", dic, tmp_path / "x.png")
    assert rc == 2 and "Traceback" not in err, err
    assert str(ckpt) in err and "pickled Python objects" in err and "torch.save(" in err
    _no_unsafe_advice(err)
