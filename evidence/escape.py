"""Escaping of text that comes from a bundle or a user file before it reaches a terminal or XML.

A bundle is input: its file names, metric units and policy sources may hold newlines
(a second, spoofed "OK" line), terminal escape sequences (cursor moves, colours, a
retitled window) or characters XML 1.0 forbids (a report that no CI reads). These
helpers make such text visible instead of acting on it.
"""

from __future__ import annotations

import re

# C0 controls but tab and newline, DEL, C1 controls, and the bidirectional overrides and
# isolates that reorder what a terminal shows (U+202A-U+202E, U+2066-U+2069)
_TERMINAL_UNSAFE = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069]")
_LINE_UNSAFE = re.compile("[\x00-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069]")
# what XML 1.0 allows: tab, LF, CR, U+0020-U+D7FF, U+E000-U+FFFD, U+10000-U+10FFFF
_XML_FORBIDDEN = re.compile("[^\t\n\r\u0020-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def _escape(m: re.Match) -> str:
    c = ord(m.group(0))
    return f"\\x{c:02x}" if c < 0x100 else f"\\u{c:04x}"


def for_terminal(text: str) -> str:
    """``text`` with control characters (but newline and tab) written as ``\\xNN`` / ``\\uNNNN``.

    For whole messages whose line breaks are the tool's own.
    """
    return _TERMINAL_UNSAFE.sub(_escape, str(text))


def shown(text: str) -> str:
    """One untrusted name (a file name, a key) for a one-line message: newlines escaped too."""
    return _LINE_UNSAFE.sub(_escape, str(text))


def for_xml(text: str) -> str:
    """``text`` with every character XML 1.0 forbids written as ``\\xNN`` (ElementTree escapes the rest)."""
    return _XML_FORBIDDEN.sub(_escape, str(text))
