"""Messages that stay within a status line: many items are named by the first few and a count."""

from __future__ import annotations

from collections.abc import Sequence


def listed(items: Sequence[str], first: int = 3, sep: str = ", ") -> str:
    """``items`` joined, naming at most ``first`` of them and then "and N more"."""
    shown = sep.join(items[:first])
    rest = len(items) - first
    return f"{shown} and {rest} more" if rest > 0 else shown


MSG_SIZE = 255  # bytes of text in a status line: the MSG lsi's 256 with the NUL


def clip(text: str, size: int = MSG_SIZE) -> str:
    """``text`` within ``size`` UTF-8 bytes, cut with "..." (whole characters) if it is longer."""
    data = text.encode()
    if len(data) <= size:
        return text
    return data[: size - 3].decode(errors="ignore") + "..."


def ending(head: str, *tail: str, size: int = MSG_SIZE) -> str:
    """``head`` and then each of ``tail``, "; "-joined within ``size`` bytes: only the head is clipped, so
    what the line ends with (how a run ended, what was restored) is never lost."""
    rest = "".join(f"; {t}" for t in tail)
    return clip(head, size - len(rest.encode())) + rest
