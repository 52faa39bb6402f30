"""``reviews.yaml``: the reviewers' dispositions of gallery atoms - format, checked reader, writer,
and the fingerprint that binds a disposition to the atom it judged.

Read by the ``gallery`` runner (docs/method.md, Galleries), written by the page of
``evidence review``. One entry per atom id::

    17:
      disposition: accepted        # accepted | rejected | unclear
      reviewer: A. Reviewer
      date: 2026-12-15
      comment: fires on the threshold bars in every domain
      fingerprint:
        dictionary: sha256:...     # the atom's dictionary vector when it was reviewed
        gallery: sha256:...        # the panels the reviewer saw

An atom id names a column of one dictionary fit, and its gallery depends on the codes
too: after a retraining or a re-fit the same id is another atom. So a disposition is
*current* only while both fingerprints equal the atom's fingerprints now; otherwise
(or without a fingerprint) it is *suspect* and the atom awaits review again, as a
requirements tool marks a link suspect when either end changed.

Fingerprints (reproducible with numpy, hashlib and json alone):

* dictionary: sha256 of the atom's column ``D[:, j]`` of the ``ksvd`` stage's
  ``dictionary.npy`` as float32 little-endian bytes (d * 4 bytes, nothing else);
* gallery: sha256 of the UTF-8 JSON ``[[image row id, patch, coefficient], ...]``
  of the panels shown, in panel order (the top patches, then the activation-quantile
  examples: docs/method.md, Galleries), written with ``separators=(",", ":")``,
  ``ensure_ascii=True``, the coefficient as the float64 value of a float32 in Python's
  shortest repr (a top patch's stored value; a quantile example's coefficient in its
  token's code, an atom picked twice there summed, then rounded to float32).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import re
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

from ..errors import ConfigError

DISPOSITIONS = ("accepted", "rejected", "unclear")
_REVIEW_KEYS = {"disposition", "reviewer", "date", "comment", "fingerprint"}
#: the parts of a fingerprint, in the order they are written and compared
FINGERPRINT_PARTS = ("dictionary", "gallery")
#: the file read when ``gallery.reviews`` is left at its default (it may be absent)
DEFAULT_REVIEWS = "reviews.yaml"
_SHA256 = re.compile(r"^sha256:[0-9a-f]{64}$")
#: review states (:func:`review_state`)
CURRENT, SUSPECT, AWAITING = "current", "suspect", "awaiting review"


class ReviewsError(ConfigError):
    """``reviews.yaml`` is malformed; the message names the file and the atom."""


class Fingerprint(NamedTuple):
    """What a reviewer judged: the atom's dictionary vector and its gallery, each ``sha256:<hex>``."""

    dictionary: str
    gallery: str


class Review(NamedTuple):
    """One reviewer's disposition of one atom."""

    disposition: str
    reviewer: str
    date: str  # YYYY-MM-DD
    comment: str
    fingerprint: Fingerprint | None = None  #: None: written before fingerprints (always suspect)


class ReviewState(NamedTuple):
    """A shown atom's review measured against the atom now (:func:`review_state`)."""

    state: str  #: CURRENT, SUSPECT or AWAITING
    review: Review | None
    changed: tuple[str, ...]  #: for SUSPECT: the FINGERPRINT_PARTS that differ, or ("fingerprint",) if none recorded

    @property
    def awaiting(self) -> bool:
        """Whether the atom counts as awaiting review (no review, or a suspect one)."""
        return self.state != CURRENT

    def text(self) -> str:
        """One phrase for tables and captions, e.g. ``suspect: dictionary vector changed``."""
        if self.state != SUSPECT:
            return self.state
        if self.changed == ("fingerprint",):
            return "suspect: no fingerprint recorded"
        parts = {"dictionary": "dictionary vector", "gallery": "gallery"}
        return "suspect: " + " and ".join(parts[c] for c in self.changed) + " changed"


def _sha256(data: bytes) -> str:
    return "sha256:" + hashlib.sha256(data).hexdigest()


def dictionary_fingerprint(D: np.ndarray, j: int) -> str:
    """``sha256:<hex>`` of atom ``j``: column ``D[:, j]`` of ``D`` [d, K] as float32 little-endian bytes."""
    D = np.asarray(D)
    if D.ndim != 2 or not 0 <= j < D.shape[1]:
        raise ValueError(f"dictionary_fingerprint: atom {j} of a dictionary of shape {list(D.shape)}")
    return _sha256(np.ascontiguousarray(D[:, j], dtype="<f4").tobytes())


def gallery_panels_json(panels: Sequence[tuple[str, int, float]]) -> str:
    """The canonical JSON of a gallery: ``[[image row id, patch, coefficient], ...]`` in panel order."""
    rows = [[str(r), int(p), float(np.float32(v))] for r, p, v in panels]
    return json.dumps(rows, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def gallery_fingerprint(panels: Sequence[tuple[str, int, float]]) -> str:
    """``sha256:<hex>`` of :func:`gallery_panels_json` (panels: (image row id, patch index, coefficient))."""
    return _sha256(gallery_panels_json(panels).encode("ascii"))


def atom_fingerprint(D: np.ndarray, j: int, panels: Sequence[tuple[str, int, float]]) -> Fingerprint:
    """The current :class:`Fingerprint` of atom ``j`` of ``D`` [d, K] shown with ``panels``."""
    return Fingerprint(dictionary_fingerprint(D, j), gallery_fingerprint(panels))


def review_state(review: Review | None, current: Fingerprint) -> ReviewState:
    """Whether ``review`` still judges the atom whose fingerprint is ``current`` now."""
    if review is None:
        return ReviewState(AWAITING, None, ())
    if review.fingerprint is None:
        return ReviewState(SUSPECT, review, ("fingerprint",))
    changed = tuple(k for k in FINGERPRINT_PARTS if getattr(review.fingerprint, k) != getattr(current, k))
    return ReviewState(SUSPECT if changed else CURRENT, review, changed)


def reviews_path(config) -> Path | None:
    """The reviews file to read: None when disabled, or when the default file is absent."""
    value = config.section("gallery").reviews
    if not value:
        return None
    p = config.resolve_path(value)
    if value == DEFAULT_REVIEWS and not p.is_file():
        return None  # an explicitly named file that is missing is an error (raised when inputs are hashed)
    return p


def load_reviews(path: Path, shown: set[int]) -> dict[int, Review]:
    """Read and check ``reviews.yaml``: atom id -> :class:`Review` (atoms of ``shown`` only).

    Raises :class:`ReviewsError` naming the file and the atom for an unknown or unshown
    atom, a disposition other than accepted / rejected / unclear, a date that is not a
    real YYYY-MM-DD date, an empty reviewer, a fingerprint that is not a mapping of
    dictionary and gallery to ``sha256:<64 hex>``, or a key other than disposition,
    reviewer, date, comment, fingerprint. An empty file holds no reviews; a review without
    a fingerprint is read (and is suspect, :func:`review_state`).
    """
    from ..safeload import load_yaml_file

    data = load_yaml_file(path, "reviews", ReviewsError)  # duplicate atom ids, bad dates, bombs refused
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ReviewsError(f"{path}: expected a mapping of atom id -> review, got {type(data).__name__}")
    out: dict[int, Review] = {}
    for key, entry in data.items():
        atom = _atom_id(path, key)
        if atom not in shown:
            raise ReviewsError(f"{path}: atom {key}: not shown in this gallery (shown: "
                               f"{', '.join(map(str, sorted(shown)))}); a review applies to an atom of this "
                               f"run's dictionary; list it in gallery.atoms or remove the entry")
        if atom in out:
            raise ReviewsError(f"{path}: atom {key}: reviewed twice")
        out[atom] = _review(path, key, entry)
    return out


def _atom_id(path: Path, key: Any) -> int:
    if isinstance(key, int) and not isinstance(key, bool) and key >= 0:
        return key
    # ASCII digits only: str.isdigit() accepts "²", which int() refuses
    if isinstance(key, str) and re.fullmatch(r"[0-9]+", key.strip()):
        return int(key)
    raise ReviewsError(f"{path}: atom {key!r}: expected an atom id (an integer >= 0) as the key")


def _review(path: Path, key: Any, entry: Any) -> Review:
    where = f"{path}: atom {key}"
    if not isinstance(entry, dict):
        raise ReviewsError(f"{where}: expected a mapping with disposition, reviewer, date, comment")
    extra = sorted(set(map(str, entry)) - _REVIEW_KEYS)
    if extra:
        raise ReviewsError(f"{where}: unknown field(s) {', '.join(extra)}; expected disposition, reviewer, "
                           f"date, comment, fingerprint")
    missing = [k for k in ("disposition", "reviewer", "date") if k not in entry]
    if missing:
        raise ReviewsError(f"{where}: missing field(s) {', '.join(missing)}")
    disp = entry["disposition"]
    if disp not in DISPOSITIONS:
        raise ReviewsError(f"{where}: disposition: expected one of {', '.join(DISPOSITIONS)}, got {disp!r}")
    reviewer = entry["reviewer"]
    if not isinstance(reviewer, str) or not reviewer.strip():
        raise ReviewsError(f"{where}: reviewer: expected the reviewer's name, got {reviewer!r}")
    comment = entry.get("comment", "")
    if comment is None:
        comment = ""
    if not isinstance(comment, str):
        raise ReviewsError(f"{where}: comment: expected text, got {comment!r}")
    fp = _fingerprint(where, entry["fingerprint"]) if "fingerprint" in entry else None
    return Review(disp, reviewer.strip(), _date(where, entry["date"]), comment.strip(), fp)


def _fingerprint(where: str, value: Any) -> Fingerprint:
    if not isinstance(value, dict) or set(map(str, value)) != set(FINGERPRINT_PARTS):
        raise ReviewsError(f"{where}: fingerprint: expected a mapping with exactly dictionary and gallery, got "
                           f"{value!r}")
    for k in FINGERPRINT_PARTS:
        if not isinstance(value[k], str) or not _SHA256.match(value[k]):
            raise ReviewsError(f"{where}: fingerprint.{k}: expected sha256:<64 lowercase hex digits>, got "
                               f"{value[k]!r}")
    return Fingerprint(value["dictionary"], value["gallery"])


def _date(where: str, value: Any) -> str:
    # YAML reads an unquoted 2026-12-15 as a date already; a quoted one arrives as text
    if isinstance(value, _dt.datetime):
        raise ReviewsError(f"{where}: date: expected a date YYYY-MM-DD without a time, got {value}")
    if isinstance(value, _dt.date):
        return value.isoformat()
    if isinstance(value, str) and len(value) == 10:
        try:
            return _dt.date.fromisoformat(value).isoformat()
        except ValueError:
            pass
    raise ReviewsError(f"{where}: date: expected a real date YYYY-MM-DD, got {value!r}")


# ----------------------------------------------------------------------------- writer

# what a YAML double-quoted scalar may hold unescaped: printable ASCII but the quote and the
# backslash, and printable non-ASCII of the basic plane (not the line and paragraph separators
# YAML 1.1 reads as line breaks, nor the byte-order mark)
_YAML_PLAIN_CHAR = re.compile(r"[\x20-\x21\x23-\x5b\x5d-\x7e\xa0-\u2027\u202a-\ud7ff\ue000-\ufefe\uff00-\ufffd]")


def yaml_quote(text: str) -> str:
    """``text`` as a YAML double-quoted scalar that PyYAML reads back as exactly ``text``.

    Every character outside :data:`_YAML_PLAIN_CHAR` is written as an escape (``\\"``,
    ``\\\\``, ``\\n``, ``\\uXXXX``, ``\\UXXXXXXXX``); the review page's script does the same.
    """
    out = []
    for ch in str(text):
        if _YAML_PLAIN_CHAR.match(ch):
            out.append(ch)
        elif ch in _SHORT_ESCAPES:
            out.append(_SHORT_ESCAPES[ch])
        elif ord(ch) <= 0xFFFF:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(f"\\U{ord(ch):08x}")
    return '"' + "".join(out) + '"'


_SHORT_ESCAPES = {'"': '\\"', "\\": "\\\\", "\n": "\\n", "\t": "\\t", "\r": "\\r"}


def dump_reviews(reviews: Mapping[int, Review]) -> str:
    """``reviews`` (atom id -> :class:`Review`) as the text of a ``reviews.yaml``, atoms ascending.

    Every string is double-quoted (:func:`yaml_quote`), so no name or comment can change
    the file's structure; :func:`load_reviews` reads the text back to the same reviews.
    """
    lines = ["# reviews.yaml: atom id -> review (docs/method.md, Galleries)"]
    for atom in sorted(reviews):
        r = reviews[atom]
        if r.disposition not in DISPOSITIONS:
            raise ValueError(f"atom {atom}: disposition {r.disposition!r} is not one of {', '.join(DISPOSITIONS)}")
        lines += [f"{int(atom)}:", f"  disposition: {r.disposition}", f"  reviewer: {yaml_quote(r.reviewer)}",
                  f"  date: {yaml_quote(r.date)}", f"  comment: {yaml_quote(r.comment)}"]
        if r.fingerprint is not None:
            lines += ["  fingerprint:"] + [f"    {k}: {yaml_quote(getattr(r.fingerprint, k))}"
                                           for k in FINGERPRINT_PARTS]
    return "\n".join(lines) + "\n"
