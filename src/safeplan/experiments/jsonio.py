"""JSON for machines: strict (RFC 8259) output, which has no NaN or infinity.

A metric without a value (no AV arrived, so no time of arrival; an interval that
cannot be computed) is written as ``null``; Python's default would write ``NaN``,
which strict parsers (``jq``, browsers, most languages) refuse. Readers of these files
in safeplan take ``null`` back as NaN (``numbers``).
"""

from __future__ import annotations

import json
import math
from typing import Any


def strict(value: Any) -> Any:
    """``value`` with NaN and infinities as None and NumPy scalars as Python ones."""
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict(v) for v in value]
    number = value.item() if hasattr(value, "item") else value  # NumPy scalars
    if isinstance(number, float) and not math.isfinite(number):
        return None
    return number


def dumps(value: Any, **kwargs) -> str:
    return json.dumps(strict(value), allow_nan=False, **kwargs)


def number(value: float | None) -> float:
    """A number read from such a file: ``null`` is NaN."""
    return math.nan if value is None else float(value)
