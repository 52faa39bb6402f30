"""A WeasyPrint URL fetcher confined to one bundle directory.

Only ``file:`` URLs that resolve (symlinks followed) inside the bundle, and inline
``data:`` URLs, are served. Everything else - http(s), ftp, ``file://`` outside the
bundle, ``..`` escapes - is refused, recorded in ``refused`` and never opened. An SVG
file is served as the PDF's copy of it (:func:`.figures.print_svg`).
"""

from __future__ import annotations

import mimetypes
import re
from pathlib import Path
from urllib.parse import unquote, urlsplit

from weasyprint.urls import URLFetcher, URLFetcherResponse

from .figures import print_svg

_SCHEME = re.compile(r"^([a-zA-Z][a-zA-Z0-9.+-]*):")


class BundleFetcher(URLFetcher):
    """Serve files inside ``root`` only; see module docstring."""

    def __init__(self, root: str | Path):
        super().__init__(allowed_protocols=("file", "data"), allow_redirects=False, fail_on_errors=False)
        self.root = Path(root).resolve()
        self.refused: list[tuple[str, str]] = []
        self.served: list[str] = []

    def _refuse(self, url: str, reason: str):
        self.refused.append((url, reason))
        raise ValueError(f"refused {url}: {reason}")

    def fetch(self, url, headers=None):  # noqa: D102 - WeasyPrint's signature
        m = _SCHEME.match(url)
        scheme = m.group(1).lower() if m else ""
        if scheme == "data":
            return super().fetch(url, headers)
        if scheme != "file":
            return self._refuse(url, f"scheme {scheme or '(none)'!r} is not allowed (only files inside the bundle)")
        parts = urlsplit(url)
        if parts.netloc not in ("", "localhost"):
            return self._refuse(url, f"remote file host {parts.netloc!r}")
        raw = unquote(parts.path)
        if ".." in Path(raw).parts:
            return self._refuse(url, "'..' in path")
        path = Path(raw).resolve()
        if path != self.root and self.root not in path.parents:
            return self._refuse(url, f"outside the bundle {self.root}")
        if not path.is_file():
            return self._refuse(url, "no such file in the bundle")
        self.served.append(path.relative_to(self.root).as_posix())
        mime = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        body = path.read_bytes()
        if mime == "image/svg+xml":
            body = print_svg(body)
        return URLFetcherResponse(url, body=body, headers={"Content-Type": mime})
