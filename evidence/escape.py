"""Escaping of text that comes from a bundle or a user file before it reaches a terminal or XML.

A bundle is input: its file names, metric units and policy sources may hold newlines
(a second, spoofed "OK" line), terminal escape sequences (cursor moves, colours, a
retitled window) or characters XML 1.0 forbids (a report that no CI reads). These
helpers make such text visible instead of acting on it.
"""

from __future__ import annotations

import re

# C0 controls but tab and newline, DEL, C1 controls, and the bidirectional overrides and
# isolates that reorder what a terminal shows (U+202A-U+202E, U+2066-U+2069), and lone
# surrogates (no UTF-8 stream can write them)
_TERMINAL_UNSAFE = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069\ud800-\udfff]")
_LINE_UNSAFE = re.compile("[\x00-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069\ud800-\udfff]")
# what XML 1.0 allows: tab, LF, CR, U+0020-U+D7FF, U+E000-U+FFFD, U+10000-U+10FFFF
_XML_FORBIDDEN = re.compile("[^\t\n\r\u0020-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def _escape(m: re.Match) -> str:
    # \uXXXX for every character: readable in a terminal and a valid escape inside JSON text too
    return f"\\u{ord(m.group(0)):04x}"


def for_terminal(text: str) -> str:
    """``text`` with control characters (but newline and tab) written as ``\\uNNNN``.

    For whole messages whose line breaks are the tool's own.
    """
    return _TERMINAL_UNSAFE.sub(_escape, str(text))


def shown(text: str) -> str:
    """One untrusted name (a file name, a key) for a one-line message: newlines escaped too."""
    return _LINE_UNSAFE.sub(_escape, str(text))


def for_xml(text: str) -> str:
    """``text`` with every character XML 1.0 forbids written as ``\\uNNNN`` (ElementTree escapes the rest)."""
    return _XML_FORBIDDEN.sub(_escape, str(text))


class TerminalSafeStream:
    """A text stream that writes everything through :func:`for_terminal` (the CLI's stdout and stderr).

    One place for all output: a message that forgot to escape a name from a bundle
    still cannot move the cursor, clear the screen or reorder the text. Line breaks and
    tabs pass; every other attribute is the wrapped stream's.
    """

    def __init__(self, stream) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        self._stream.write(for_terminal(text))
        return len(text)

    def __getattr__(self, name: str):
        return getattr(self._stream, name)
