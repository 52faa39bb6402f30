"""The PDF writer's shortcuts (evidence/render/fastpdf.py): same file, same pixels, put back afterwards."""

import io
import zlib

import numpy as np
import pydyf
import pytest
from PIL import Image

from evidence.render import fastpdf
from evidence.render.fastpdf import fast_paths, png_idat

weasyprint = pytest.importorskip("weasyprint")


def _png(mode: str, size=(37, 23), **save) -> tuple[bytes, np.ndarray]:
    rng = np.random.default_rng(len(mode))
    shape = (size[1], size[0]) + (() if mode in ("L", "P", "I;16") else (len(mode),))
    dtype = np.uint16 if mode == "I;16" else np.uint8
    pixels = rng.integers(0, 65535 if mode == "I;16" else 255, size=shape, dtype=dtype)
    if mode == "P":
        img = Image.fromarray(pixels).convert("P")
    else:
        img = Image.fromarray(pixels) if mode == "I;16" else Image.fromarray(pixels, mode=mode)
    assert img.mode == mode
    buf = io.BytesIO()
    img.save(buf, format="PNG", **save)
    return buf.getvalue(), pixels


def _chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    out, pos = [], 8
    while pos < len(data):
        n = int.from_bytes(data[pos:pos + 4], "big")
        out.append((data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]))
        pos += 12 + n
    return out


def _unfilter(raw: bytes, width: int, height: int, bpp: int) -> np.ndarray:
    """PNG row filters undone (the reference decoder of the PNG specification, section 9)."""
    stride, rows, prev, pos = width * bpp, [], bytearray(width * bpp), 0
    for _ in range(height):
        kind, line = raw[pos], bytearray(raw[pos + 1:pos + 1 + stride])
        pos += 1 + stride
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b, c = prev[i], (prev[i - bpp] if i >= bpp else 0)
            if kind == 1:
                line[i] = (line[i] + a) & 255
            elif kind == 2:
                line[i] = (line[i] + b) & 255
            elif kind == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif kind == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append(bytes(line))
        prev = line
    return np.frombuffer(b"".join(rows), np.uint8)


@pytest.mark.parametrize("mode,bpp", [("RGB", 3), ("L", 1)])
def test_png_idat_is_the_filtered_rows_of_a_plain_png(mode, bpp):
    data, pixels = _png(mode, optimize=True)  # optimize: several IDAT filter kinds in play
    idat = png_idat(data)
    assert idat == b"".join(body for kind, body in _chunks(data) if kind == b"IDAT")
    decoded = _unfilter(zlib.decompress(idat), pixels.shape[1], pixels.shape[0], bpp)
    assert np.array_equal(decoded, pixels.reshape(-1))


def test_png_idat_spans_several_idat_chunks():
    data, pixels = _png("RGB", size=(300, 200))
    chunks = _chunks(data)
    idat = b"".join(b for k, b in chunks if k == b"IDAT")
    # the same file with its IDAT cut in three chunks (CRC is not checked by the reader)
    parts = [idat[:10], idat[10:500], idat[500:]]
    head = data[:8] + b"".join(len(b).to_bytes(4, "big") + k + b + b"\0\0\0\0" for k, b in chunks[:1])
    body = b"".join(len(p).to_bytes(4, "big") + b"IDAT" + p + b"\0\0\0\0" for p in parts)
    split = head + body + (0).to_bytes(4, "big") + b"IEND" + b"\0\0\0\0"
    assert png_idat(split) == idat


@pytest.mark.parametrize("mode,save", [("RGBA", {}), ("LA", {}), ("P", {}), ("I;16", {}),
                                       ("RGB", {"interlace": 1}), ("L", {"transparency": 7})])
def test_png_idat_refuses_what_a_pdf_cannot_take_as_is(mode, save):
    data, _ = _png(mode, **{k: v for k, v in save.items() if k != "interlace"})
    if save.get("interlace"):  # Pillow writes no interlaced PNG: the header says so, its CRC redone
        ihdr = data[12:28] + b"\x01"
        data = data[:28] + b"\x01" + zlib.crc32(ihdr).to_bytes(4, "big") + data[33:]
    assert png_idat(data) is None


@pytest.mark.parametrize("cut", [0, 8, 20, 33, -12, -5])
def test_png_idat_refuses_truncated_or_foreign_bytes(cut):
    data, _ = _png("RGB")
    assert png_idat(data[:cut] if cut else b"GIF89a" + data[6:]) is None


def _pdf(tmp_path, html: str, fast: bool) -> bytes:
    out = tmp_path / ("fast.pdf" if fast else "plain.pdf")
    doc = weasyprint.HTML(string=html, base_url=str(tmp_path) + "/")
    if fast:
        with fast_paths() as applied:
            doc.write_pdf(out, pdf_identifier=b"bundle-id", pdf_variant="pdf/a-3b", pdf_tags=True)
        assert set(applied) == {"serialize-once", "zlib-level", "png-passthrough"}
    else:
        doc.write_pdf(out, pdf_identifier=b"bundle-id", pdf_variant="pdf/a-3b", pdf_tags=True)
    return out.read_bytes()


HTML = ("<html lang='en'><head><title>t</title></head><body><h1 id='h'>Heading</h1>"
        + "".join(f"<p>Paragraph {i} with <a href='#h'>a link</a>.</p>" for i in range(40))
        + "<table>" + "".join(f"<tr><td>{i}</td><td>{i * i}</td></tr>" for i in range(30)) + "</table>"
        + "{images}</body></html>")


def test_serialize_once_writes_the_same_bytes(tmp_path, monkeypatch):
    """Only the first shortcut on: the file is byte-identical to WeasyPrint's own."""
    monkeypatch.setattr(fastpdf, "ZLIB_LEVEL", 9)  # zlib level as pydyf's
    (tmp_path / "a.png").write_bytes(_png("RGBA")[0])  # goes WeasyPrint's way either way
    html = HTML.replace("{images}", "<img src='a.png' alt='a'>")
    plain = _pdf(tmp_path, html, fast=False)
    fast = _pdf(tmp_path, html, fast=True)
    assert fast == plain


def test_fast_pdf_shows_the_same_pixels_and_text(tmp_path):
    pypdf = pytest.importorskip("pypdf")
    sources = {}
    # compress_level 1: bytes that Pillow's own re-encoding (level 6) would not give again
    for name, mode, save in [("rgb", "RGB", {"compress_level": 1}), ("grey", "L", {"compress_level": 1}),
                             ("alpha", "RGBA", {}), ("palette", "P", {})]:
        data, pixels = _png(mode, **save)
        (tmp_path / f"{name}.png").write_bytes(data)
        sources[name] = pixels
    html = HTML.replace("{images}", "".join(f"<img src='{n}.png' alt='{n}'>" for n in sources))
    fast, plain = _pdf(tmp_path, html, fast=True), _pdf(tmp_path, html, fast=False)
    assert len(fast) < len(plain) * 1.05
    got = {}
    for label, data in (("fast", fast), ("plain", plain)):
        reader = pypdf.PdfReader(io.BytesIO(data))
        got[label] = ("".join(p.extract_text() for p in reader.pages),
                      # the pages share one resource dictionary: each image once, by name
                      list({im.name: np.asarray(im.image.convert("RGB"))
                            for p in reader.pages for im in p.images}.values()))
    assert got["fast"][0] == got["plain"][0] and "Paragraph 39" in got["fast"][0]
    assert len(got["fast"][1]) == len(got["plain"][1]) == len(sources)
    for a, b in zip(got["fast"][1], got["plain"][1]):
        assert np.array_equal(a, b)
    rgb = [np.asarray(Image.fromarray(p).convert("RGB")) for p in sources.values()]
    assert any(np.array_equal(g, rgb[0]) for g in got["fast"][1])  # the passed-through RGB image
    assert any(np.array_equal(g, rgb[1]) for g in got["fast"][1])  # and the grey one
    # the RGB and grey images are stored as their files' own IDAT data (copied, not re-encoded)
    raw = {bytes(o._data) for o in _image_streams(pypdf, fast)}
    for name in ("rgb", "grey"):
        assert png_idat((tmp_path / f"{name}.png").read_bytes()) in raw
    assert not {png_idat((tmp_path / f"{n}.png").read_bytes()) for n in ("rgb", "grey")} & \
        {bytes(o._data) for o in _image_streams(pypdf, plain)}  # WeasyPrint's own way encodes anew


def _image_streams(pypdf, data: bytes) -> list:
    reader = pypdf.PdfReader(io.BytesIO(data))
    out = []
    for i in range(1, len(reader.xref_objStm) + 4000):
        try:
            obj = reader.get_object(i)
        except Exception:
            continue
        if isinstance(obj, pypdf.generic.StreamObject) and obj.get("/Subtype") == "/Image":
            out.append(obj)
    return out


def test_objects_are_kept_only_while_a_pdf_is_written():
    """Outside PDF.write an object changed after serialization serializes anew (nothing stale)."""
    with fast_paths():
        d = pydyf.Dictionary({"A": 1})
        d.number = 7  # an indirect object
        assert d.data == b"<</A 1>>"
        d["A"] = 2
        assert d.data == b"<</A 2>>"


def test_a_second_thread_waits_for_the_first_block():
    import threading

    inside, order = threading.Event(), []

    def other():
        inside.wait()
        with fast_paths() as applied:
            order.append(("other", bool(applied)))

    t = threading.Thread(target=other)
    t.start()
    with fast_paths() as applied:
        inside.set()
        t.join(0.3)  # cannot get in meanwhile
        order.append(("first", bool(applied)))
    t.join()
    assert order == [("first", True), ("other", True)]
    with fast_paths() as outer, fast_paths() as inner:  # nested in one thread: applied once
        assert outer and inner == []


def test_fast_paths_are_put_back():
    before = tuple(c.__dict__["data"] for c in (pydyf.Stream, pydyf.Dictionary, pydyf.Array, pydyf.String)) + (
        pydyf.PDF.__dict__["write"], pydyf.zlib, weasyprint.images.RasterImage.__dict__["_get_png_data"])
    with pytest.raises(RuntimeError), fast_paths():
        assert pydyf.Stream.__dict__["data"] is not before[0]
        raise RuntimeError("an error inside the block")
    after = tuple(c.__dict__["data"] for c in (pydyf.Stream, pydyf.Dictionary, pydyf.Array, pydyf.String)) + (
        pydyf.PDF.__dict__["write"], pydyf.zlib, weasyprint.images.RasterImage.__dict__["_get_png_data"])
    assert after == before


def test_a_library_of_another_shape_is_left_alone(monkeypatch):
    """Where pydyf's objects are not of the expected shape, that shortcut is skipped, not forced."""
    monkeypatch.setattr(pydyf, "zlib", None)
    monkeypatch.delattr(pydyf.PDF, "write")
    with fast_paths() as applied:
        assert "zlib-level" not in applied and "serialize-once" not in applied
