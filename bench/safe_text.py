"""Text from outside the bench, made safe for where it is shown.

Operator names, DUT serials, station ids, reasons and whatever a recording's metadata
holds come from people, station files and drives; none of it may steer a terminal
(escape sequences: a cleared screen, a fake ``PASS`` line), break a CI's XML parser or
run script in a rendered Markdown report. Each output format uses one function here:

- :func:`printable` for terminals and log lines: control and invisible formatting
  characters (C0, DEL, C1, bidirectional overrides, ...) become visible escapes
  (``\\x1b``, ``\\u202e``), so what was there can still be seen and nothing acts on it.
- :func:`xml_text` for XML 1.0: characters XML 1.0 forbids become the same visible
  escapes (ElementTree escapes ``<`` and ``&`` itself).
- :func:`without_traceback` for error messages of libraries that embed a traceback.
- :func:`markdown_text` for Markdown (GitHub, GitLab): HTML is escaped, characters that
  would start Markdown formatting are backslash-escaped, pipes and line breaks cannot
  break a table row.
"""

from __future__ import annotations

import re
import unicodedata

# characters XML 1.0 allows: #x9 | #xA | #xD | [#x20-#xD7FF] | [#xE000-#xFFFD] | [#x10000-]
_NOT_XML = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")
# one pass: HTML's five special characters as entities, then the characters that start
# inline Markdown (emphasis, code, links, images, strike-through, table cells) escaped
_MARKDOWN_TABLE = str.maketrans({
    "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;",
    **{c: "\\" + c for c in "\\`*[]|~!"},
})
# an underscore inside a word never starts emphasis (GFM): only those at a word's edge are
# escaped, so names like amplitude_step stay readable in the .md source
_EDGE_UNDERSCORE = re.compile(r"(?<![0-9A-Za-z])_|_(?![0-9A-Za-z])")


def _escape(char: str) -> str:
    code = ord(char)
    if code <= 0xFF:
        return f"\\x{code:02x}"
    return f"\\u{code:04x}" if code <= 0xFFFF else f"\\U{code:08x}"


def _escape_match(match: re.Match[str]) -> str:
    return _escape(match.group(0))


def printable(text: object, *, keep_newlines: bool = False) -> str:
    """``text`` with every control and invisible formatting character as a visible escape
    (``\\x1b[2J`` shows as the text ``\\x1b[2J``); newlines stay with ``keep_newlines``."""
    value = str(text)
    if value.isprintable():  # the common case, fast
        return value
    out = []
    for char in value:
        if char.isprintable() or (keep_newlines and char == "\n"):
            out.append(char)
        elif unicodedata.category(char) == "Zs":  # other spaces: shown as a space
            out.append(" ")
        else:
            out.append(_escape(char))
    return "".join(out)


_TRACEBACK = "Traceback (most recent call last):"


def without_traceback(text: str) -> str:
    """``text`` up to a Python traceback embedded in it (python-can puts one into some of
    its error messages, e.g. ``CanError("Failed to receive: ... Traceback ...")``)."""
    head, found, _ = text.partition(_TRACEBACK)
    return head.rstrip() if found else text


def xml_text(text: str) -> str:
    """``text`` with the characters XML 1.0 forbids (most C0 controls, lone surrogates,
    U+FFFE/U+FFFF) as visible escapes; tab, newline and carriage return stay."""
    return _NOT_XML.sub(_escape_match, text)


def markdown_text(text: object) -> str:
    """``text`` safe in a Markdown table cell: printable, HTML escaped (``<img ...>`` is
    shown, not rendered), Markdown punctuation backslash-escaped, one line."""
    value = printable(str(text).replace("\r\n", " ").replace("\n", " ").replace("\r", " "))
    return _EDGE_UNDERSCORE.sub(r"\\_", value.translate(_MARKDOWN_TABLE))


__all__ = ["markdown_text", "printable", "without_traceback", "xml_text"]
