"""Small text formatters shared by the logs, reports and the claims ledger."""

from __future__ import annotations

import math


def hms(s: float) -> str:
    """Seconds as ``h:mm:ss`` (``?`` when not finite)."""
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def md_cell(text: object) -> str:
    """Text safe inside a markdown table row or list item (no pipes, no line breaks)."""
    return " ".join(str(text).split()).replace("|", "\\|")
