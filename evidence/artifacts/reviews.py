"""``reviews.yaml``: the reviewers' dispositions of gallery atoms - format, checked reader.

Read by the ``gallery`` runner (docs/method.md, Galleries). One entry per atom id::

    17:
      disposition: accepted        # accepted | rejected | unclear
      reviewer: A. Reviewer
      date: 2026-12-15
      comment: fires on the threshold bars in every domain
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Any, NamedTuple

from ..errors import ConfigError

DISPOSITIONS = ("accepted", "rejected", "unclear")
_REVIEW_KEYS = {"disposition", "reviewer", "date", "comment"}
#: the file read when ``gallery.reviews`` is left at its default (it may be absent)
DEFAULT_REVIEWS = "reviews.yaml"


class ReviewsError(ConfigError):
    """``reviews.yaml`` is malformed; the message names the file and the atom."""


class Review(NamedTuple):
    """One reviewer's disposition of one atom."""

    disposition: str
    reviewer: str
    date: str  # YYYY-MM-DD
    comment: str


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
    real YYYY-MM-DD date, an empty reviewer, or a key other than disposition, reviewer,
    date, comment. An empty file holds no reviews.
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
    if isinstance(key, str) and key.strip().isdigit():
        return int(key)
    raise ReviewsError(f"{path}: atom {key!r}: expected an atom id (an integer >= 0) as the key")


def _review(path: Path, key: Any, entry: Any) -> Review:
    where = f"{path}: atom {key}"
    if not isinstance(entry, dict):
        raise ReviewsError(f"{where}: expected a mapping with disposition, reviewer, date, comment")
    extra = sorted(set(map(str, entry)) - _REVIEW_KEYS)
    if extra:
        raise ReviewsError(f"{where}: unknown field(s) {', '.join(extra)}; expected disposition, reviewer, "
                           f"date, comment")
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
    return Review(disp, reviewer.strip(), _date(where, entry["date"]), comment.strip())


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
