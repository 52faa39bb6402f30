"""Bounded image reading: the header is checked before any pixel memory is spent.

Every image the data loaders (:mod:`evidence.data.lard`, and through it the crop
datasets and ``evidence data check``) and ``evidence monitor score`` read goes
through this module. Only PNG and JPEG are accepted (the formats LARD and the
synthetic generator write); anything else is refused by name, not handed to
OpenCV's many decoders.

Before decoding, the header gives the size: PNG from its ``IHDR`` chunk, JPEG
from its first start-of-frame (``SOF0``..``SOF15``) segment. Refused, as a
:class:`ImageError` (a :class:`~evidence.errors.UserError`) naming the image and the size it claims:

* a file or byte string of 0 bytes, or over :data:`MAX_IMAGE_FILE_BYTES`;
* an unrecognised, damaged or truncated header, or a width or height of 0;
* more than :data:`MAX_IMAGE_PIXELS` pixels (a 30000 x 30000 PNG compresses to
  under 1 MB and decodes to 2.7 GB);
* a truncated image: a PNG without its ``IEND`` chunk, a JPEG without an
  end-of-image marker after its frame header.

Only then is the image decoded (``cv2.imdecode``), so the memory a hostile file
can make us spend is bounded by the cap (at most about 40 M pixels x 3 bytes,
plus the decoder's working buffers).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UserError

#: The most pixels (width x height) an image may have to be decoded: 40 megapixels, about
#: six times a LARD image (2448 x 2648) and 120 MB of RGB pixels. Larger images are refused
#: from their header, before decoding.
MAX_IMAGE_PIXELS = 40_000_000

#: The largest image file (or inline image) read at all: 256 MiB, far above any 40 MP PNG or JPEG.
MAX_IMAGE_FILE_BYTES = 256 * 2**20

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_IEND = b"IEND\xaeB`\x82"  # the IEND chunk type and its (fixed) CRC
_JPEG_SOI = b"\xff\xd8"
_JPEG_EOI = b"\xff\xd9"
_HEAD = 1 << 16  # bytes read for a header check of a file
_TAIL = 1 << 16  # bytes at the end of a file searched for the end marker


class ImageError(UserError):
    """An image refused or undecodable: ``name`` (the file, or what the bytes are) and ``reason``."""

    def __init__(self, name: str, reason: str):
        super().__init__(f"{name}: {reason}")
        self.name, self.reason = name, reason


@dataclass(frozen=True)
class ImageHeader:
    """What the header of a PNG / JPEG says: format, size, and where the header part ends."""

    format: str  # "PNG" or "JPEG"
    width: int
    height: int
    end: int  # offset just past IHDR / the SOF segment: the end marker must come after it

    @property
    def pixels(self) -> int:
        return self.width * self.height


def parse_header(data: bytes) -> ImageHeader | None:
    """The :class:`ImageHeader` of a PNG or JPEG from its first bytes, or None if not recognised.

    ``data`` must hold the file's beginning (PNG: 33 bytes; JPEG: up to the end of its SOF segment).
    """
    if data[:8] == PNG_SIGNATURE:
        if len(data) < 33 or data[12:16] != b"IHDR" or struct.unpack(">I", data[8:12])[0] != 13:
            return None
        w, h = struct.unpack(">II", data[16:24])
        return ImageHeader("PNG", int(w), int(h), 33)
    if data[:2] == _JPEG_SOI:
        i, n = 2, len(data)
        while i + 4 <= n:
            if data[i] != 0xFF:
                return None
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a segment
                i += 2
                continue
            if marker in (0xD9, 0xDA):  # end of image / start of scan before any frame header
                return None
            (seglen,) = struct.unpack(">H", data[i + 2:i + 4])
            if seglen < 2:
                return None
            # SOF0..SOF15 except DHT (C4), JPG (C8), DAC (CC)
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                if i + 9 > n or seglen < 7:
                    return None
                h, w = struct.unpack(">HH", data[i + 5:i + 9])
                return ImageHeader("JPEG", int(w), int(h), i + 2 + seglen)
            i += 2 + seglen
    return None


def image_size_from_header(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` read from a PNG or JPEG header, or None if not recognised."""
    h = parse_header(data)
    return (h.width, h.height) if h is not None else None


def _checked_header(data: bytes, name: str, size: int) -> ImageHeader:
    """The header of ``data`` (the image's first bytes; ``size`` the whole image's), or a UserError."""
    if size == 0:
        raise ImageError(name, "image is empty (0 bytes)")
    if size > MAX_IMAGE_FILE_BYTES:
        raise ImageError(name, f"image is {size} bytes, over the limit of {MAX_IMAGE_FILE_BYTES} bytes "
                        f"(evidence.data.imageio.MAX_IMAGE_FILE_BYTES); not read")
    h = parse_header(data)
    if h is None:
        if data[:8] == PNG_SIGNATURE:
            raise ImageError(name, f"PNG header is damaged or truncated (no valid IHDR chunk; {size} bytes)")
        if data[:2] == _JPEG_SOI:
            raise ImageError(name, f"JPEG header is damaged or truncated (no frame header (SOF) before the "
                            f"image data; {size} bytes)")
        raise ImageError(name, f"not a PNG or JPEG image (the file starts with {data[:8]!r}; {size} bytes)")
    if h.width < 1 or h.height < 1:
        raise ImageError(name, f"{h.format} header gives an invalid size {h.width} x {h.height} px")
    if h.pixels > MAX_IMAGE_PIXELS:
        raise ImageError(name, f"{h.format} header says {h.width} x {h.height} px ({h.pixels / 1e6:.0f} "
                        f"megapixels, {size} bytes), over the limit of {MAX_IMAGE_PIXELS / 1e6:.0f} megapixels "
                        f"(evidence.data.imageio.MAX_IMAGE_PIXELS); not decoded")
    return h


def _has_end(data: bytes, h: ImageHeader, base: int = 0) -> bool:
    """Whether ``data`` (the image's bytes from offset ``base`` on) holds the end marker after the header."""
    marker = _PNG_IEND if h.format == "PNG" else _JPEG_EOI
    return data.find(marker, max(0, h.end - base)) != -1


def _truncated(name: str, h: ImageHeader, size: int) -> ImageError:
    what = "its IEND chunk" if h.format == "PNG" else "an end-of-image marker"
    return ImageError(name, f"{h.format} image ({h.width} x {h.height} px) is truncated: {size} bytes, "
                     f"without {what}")


def check_image_bytes(data: bytes, name: str) -> ImageHeader:
    """Check encoded image bytes without decoding them (see the module docstring); UserError names ``name``."""
    h = _checked_header(data, name, len(data))  # the JPEG scan hops from segment to segment
    if not _has_end(data, h):
        raise _truncated(name, h, len(data))
    return h


def decode_image_bytes(data: bytes, name: str) -> np.ndarray:
    """Check, then decode encoded PNG / JPEG bytes to RGB uint8 ``[H, W, 3]``; UserError names ``name``."""
    h = check_image_bytes(data, name)
    import cv2

    try:
        arr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    except cv2.error:  # malformed data some decoders raise on rather than fail
        arr = None
    if arr is None or arr.ndim != 3 or arr.shape[2] != 3:
        raise ImageError(name, f"{h.format} image ({h.width} x {h.height} px) cannot be decoded "
                        f"(damaged image data)")
    return cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)


def _file_size(path: Path) -> int:
    try:
        st = path.stat()
    except OSError as e:
        raise ImageError(str(path), f"cannot read image: {e.strerror or e}") from None
    if not path.is_file():
        raise ImageError(str(path), "not a regular file (expected a PNG or JPEG image)")
    return st.st_size


def read_image_bytes(path: str | Path) -> bytes:
    """The bytes of an image file, refusing an empty one or one over :data:`MAX_IMAGE_FILE_BYTES` unread."""
    path = Path(path)
    size = _file_size(path)
    if size == 0 or size > MAX_IMAGE_FILE_BYTES:
        _checked_header(b"", str(path), size)  # raises the message for the size
    try:
        with open(path, "rb") as f:
            return f.read(MAX_IMAGE_FILE_BYTES + 1)
    except OSError as e:
        raise ImageError(str(path), f"cannot read image: {e.strerror or e}") from None


def read_image_file(path: str | Path) -> np.ndarray:
    """A PNG / JPEG file as RGB uint8 ``[H, W, 3]``, its header checked first; UserError names the file."""
    return decode_image_bytes(read_image_bytes(path), str(path))


def check_image_file(path: str | Path) -> ImageHeader:
    """Check an image file from its first and last 64 KiB, without decoding; UserError names the file.

    The whole file is read only when the JPEG frame header or the end marker lies outside those.
    """
    path = Path(path)
    name = str(path)
    size = _file_size(path)
    try:
        with open(path, "rb") as f:
            head = f.read(_HEAD)
            if size <= 2 * _HEAD:
                head += f.read()
                return check_image_bytes(head, name)
            h = parse_header(head)
            if h is None and head[:2] == _JPEG_SOI:  # the frame header may lie further on
                return check_image_bytes(read_image_bytes(path), name)
            h = _checked_header(head, name, size)
            base = max(size - _TAIL, h.end)
            f.seek(base)
            if _has_end(f.read(_TAIL), h, base):
                return h
    except OSError as e:
        raise ImageError(str(path), f"cannot read image: {e.strerror or e}") from None
    return check_image_bytes(read_image_bytes(path), name)  # bytes after the end marker: look at all of it
