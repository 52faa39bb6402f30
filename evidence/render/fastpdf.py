"""Three shortcuts in how WeasyPrint writes a PDF, applied for one render (:func:`fast_paths`).

Measured on the demo dossier (benchmarks/render.py), the first two took 0.6 s off a 6.3 s
render, and the third most of the cost of its opaque PNG figures:

* **Each indirect object is serialized once.** With a file identifier (PDF/A needs
  one) pydyf serializes every object twice: once to write it, once more to hash the
  whole file for the trailer's ``/ID``, compressing every stream a second time. While
  :meth:`pydyf.PDF.write` runs, nothing changes an object any more, so the bytes of the
  first pass are kept on the object and reused. The file is byte for byte the same.
* **Streams are deflated at zlib level 6, not 9.** Level 9 searches much longer for
  matches and gains under 1 % on the dossier's content streams, fonts and attachments.
* **PNG images that are already what the PDF stores are copied, not re-encoded.** A PDF
  image with ``/FlateDecode`` and a PNG predictor holds exactly the concatenated IDAT
  data of an 8-bit, non-interlaced, grey or RGB PNG without a palette or transparency.
  WeasyPrint decodes every PNG and encodes it again (tens of ms for a plot at 200 dpi);
  such files are now copied as they are. Any other PNG (alpha, 16-bit, palette,
  interlaced) goes WeasyPrint's own way.

Each shortcut is applied only where the library has the shape it was written against
(checked, not assumed); otherwise that shortcut is skipped and the PDF is written the
slower way. Everything is put back when the block ends, and a lock keeps a second
thread from writing a PDF meanwhile.
"""

from __future__ import annotations

import io
import os
import struct
import threading
import zlib
from contextlib import contextmanager
from typing import Any, Callable, Iterator

#: zlib level for PDF streams (pydyf's own is 9)
ZLIB_LEVEL = 6
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: PNG colour types a PDF image takes as is, with the Pillow mode each is opened as
_PLAIN_COLOUR_TYPES = {0: "L", 2: "RGB"}


def png_idat(data: bytes) -> bytes | None:
    """The concatenated IDAT data of PNG file ``data`` when a PDF can use it unchanged, else None.

    That is an 8-bit, non-interlaced PNG of colour type 0 (grey) or 2 (RGB) with no
    ``tRNS`` (transparency) or ``PLTE`` chunk: its IDAT stream is the zlib-deflated,
    PNG-filtered rows that a PDF image with ``/FlateDecode`` and ``/Predictor 15``
    decodes. Anything else, including a truncated or malformed file, gives None.
    """
    if not data.startswith(PNG_SIGNATURE):
        return None
    pos, parts, header = len(PNG_SIGNATURE), [], None
    while pos + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        if len(body) != length:
            return None
        if kind == b"IHDR":
            if length != 13:
                return None
            header = struct.unpack(">IIBBBBB", body)
            _w, _h, depth, colour, compression, filtering, interlace = header
            if depth != 8 or colour not in _PLAIN_COLOUR_TYPES or compression or filtering or interlace:
                return None
        elif header is None:
            return None  # IHDR must come first
        elif kind in (b"tRNS", b"PLTE"):
            return None
        elif kind == b"IDAT":
            parts.append(body)
        elif kind == b"IEND":
            return b"".join(parts) if parts else None
        pos += 12 + length  # length, type, data, CRC
    return None


def _png_passthrough(original: Callable[[Any], bytes]) -> Callable[[Any], bytes]:
    """WeasyPrint's ``RasterImage._get_png_data`` that copies a plain PNG's IDAT (see :func:`png_idat`)."""

    def get_png_data(pillow_image: Any) -> bytes:
        fp = getattr(pillow_image, "fp", None)
        # an image opened, not yet decoded or changed, from the very bytes WeasyPrint holds
        if (isinstance(fp, io.BytesIO) and getattr(pillow_image, "format", None) == "PNG"
                and getattr(pillow_image, "_im", True) is None):
            data = fp.getvalue()
            idat = png_idat(data)
            if idat is not None and _PLAIN_COLOUR_TYPES[data[25]] == pillow_image.mode:
                return idat
        return original(pillow_image)

    return get_png_data


class _Zlib:
    """The part of :mod:`zlib` pydyf uses, with its level replaced by :data:`ZLIB_LEVEL`."""

    def __getattr__(self, name: str) -> Any:
        return getattr(zlib, name)

    @staticmethod
    def compressobj(level: int = ZLIB_LEVEL, *args: Any, **kwargs: Any) -> Any:
        return zlib.compressobj(ZLIB_LEVEL, *args, **kwargs)


#: one block at a time per process: the shortcuts replace attributes of library classes
_LOCK = threading.RLock()


#: whether the thread holding :data:`_LOCK` is inside a block (only that thread reads or sets it)
_active = False


@contextmanager
def fast_paths() -> Iterator[list[str]]:
    """Apply the shortcuts of this module for the block; yields the names of those applied.

    Blocks in other threads of the process wait for this one to end (the shortcuts are
    process-wide); a nested block in the same thread applies nothing more.
    """
    global _active
    with _LOCK:
        if _active:
            yield []
            return
        _active = True
        try:
            with _applied() as applied:
                yield applied
        finally:
            _active = False


def _fresh_lock_in_child() -> None:
    # a child forked while another thread held the lock would otherwise wait for ever
    global _LOCK, _active
    _LOCK, _active = threading.RLock(), False


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_fresh_lock_in_child)


@contextmanager
def _applied() -> Iterator[list[str]]:
    import pydyf

    undo: list[tuple[Any, str, Any]] = []
    applied: list[str] = []

    def patch(owner: Any, name: str, value: Any) -> None:
        undo.append((owner, name, owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name)))
        setattr(owner, name, value)

    try:
        _patch_serialize_once(pydyf, patch, applied)
        if getattr(pydyf, "zlib", None) is zlib:
            patch(pydyf, "zlib", _Zlib())
            applied.append("zlib-level")
        try:
            from weasyprint.images import RasterImage
        except ImportError:
            RasterImage = None
        raw = RasterImage.__dict__.get("_get_png_data") if RasterImage is not None else None
        if isinstance(raw, staticmethod):
            patch(RasterImage, "_get_png_data", staticmethod(_png_passthrough(raw.__func__)))
            applied.append("png-passthrough")
        yield applied
    finally:
        for owner, name, value in reversed(undo):
            setattr(owner, name, value)


def _patch_serialize_once(pydyf: Any, patch: Callable, applied: list[str]) -> None:
    """Keep each indirect object's bytes while ``PDF.write`` runs (see the module docstring)."""
    classes = [getattr(pydyf, n, None) for n in ("Dictionary", "Array", "Stream", "String")]
    write = getattr(getattr(pydyf, "PDF", None), "__dict__", {}).get("write")
    if not callable(write) or not all(isinstance(c, type) and isinstance(c.__dict__.get("data"), property)
                                      for c in classes):
        return
    writing = [False]

    def once(fget: Callable[[Any], bytes]) -> property:
        def data(self: Any) -> bytes:
            # only numbered (indirect) objects, the ones listed in PDF.objects: a direct
            # object is built and dropped within one serialization
            if not writing[0] or getattr(self, "number", None) is None:
                return fget(self)
            kept = self.__dict__.get("_evidence_bytes")
            if kept is None:
                kept = self.__dict__["_evidence_bytes"] = fget(self)
            return kept
        return property(data)

    def write_once(self: Any, *args: Any, **kwargs: Any) -> Any:
        writing[0] = True
        try:
            return write(self, *args, **kwargs)
        finally:
            writing[0] = False
            for obj in self.objects:
                getattr(obj, "__dict__", {}).pop("_evidence_bytes", None)

    for cls in classes:
        patch(cls, "data", once(cls.__dict__["data"].fget))
    patch(pydyf.PDF, "write", write_once)
    applied.append("serialize-once")
