"""Numbers as the summaries print them."""

from __future__ import annotations

import math


def formatted(value: float, fmt: str) -> str:
    """``value`` formatted by ``fmt`` (e.g. "{:.3f}"), a rounding to zero without its sign: a
    grasp's clearance of -1e-14 m reads 0.000, not -0.000, which reads as a contact."""
    text = fmt.format(value)
    if isinstance(value, float) and math.isfinite(value) and text.startswith("-") and float(text) == 0.0:
        return text[1:]
    return text
