"""The one float sanitiser for outputs: a number to send, or None where there is none.

NaN and inf mean "no estimate" inside the twin; JSON has no such numbers, so they go out as
null (and on CAN as a raw value outside the DBC range, which a receiver reads as NaN).
"""

from __future__ import annotations

import math


def json_number(x: float | None, scale: float = 1.0, digits: int = 6) -> float | None:
    """``x * scale`` to ``digits`` significant digits; None for None, NaN or inf."""
    return None if x is None or not math.isfinite(x) else float(f"{x * scale:.{digits}g}")
