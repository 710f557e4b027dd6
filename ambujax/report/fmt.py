"""How numbers are written for people: one definition for the reports, the logs and the CLI.

- Quantities to 4 significant figures with their unit; strokes (and any length in m) in mm, the
  rest in SI (`shown`, `quantity`).
- Closeness to a limit always as the **margin** ``1 − value / limit``, in %, positive inside the
  limit and negative beyond it, named `MARGIN` wherever it is shown (`margin_pct`). The
  library computes margins as fractions (`ambujax.design.ride_outputs`, `final_check`); only
  what is shown is in %.
"""

from __future__ import annotations

import math

MARGIN = "margin (1 − value/limit)"
"""The name of a limit's margin in every table, figure axis and log line."""
MARGIN_ASCII = "margin (1 - value/limit)"
"""`MARGIN` for plain-ASCII outputs (terminal lines)."""


def shown(value, unit: str) -> tuple[str, str]:
    """``(number, unit)`` as an engineer reads them: lengths in mm (a value in m), the rest in
    SI, 4 significant figures; ``"—"`` for a missing or non-finite value."""
    if unit == "m":
        value, unit = None if value is None else 1e3 * value, "mm"
    if value is None or not math.isfinite(float(value)):
        return "—", unit
    return f"{float(value):.4g}", unit


def quantity(value, unit: str) -> str:
    """`shown` as one string, e.g. ``"74.25 mm"``, ``"1488 N"``."""
    num, unit = shown(value, unit)
    return num if unit in ("", "-") else f"{num} {unit}"


def margin_pct(margin, digits: int = 1) -> str:
    """A margin (a fraction) in %, signed: ``"+1.0 %"`` inside the limit, ``"−31.2 %"``
    beyond it; ``"—"`` for a failed ride (NaN) or a limit that does not apply (None)."""
    if margin is None or not math.isfinite(float(margin)):
        return "—"
    return f"{100 * float(margin):+.{digits}f} %".replace("-", "−")


def number(value, digits: int = 4) -> str:
    """A plain number to `digits` significant figures (scientific notation beyond 1e±5)."""
    if value is None or not math.isfinite(float(value)):
        return "—"
    return f"{float(value):.{digits}g}"
