"""JSON that any strict parser reads.

RFC 8259 has no NaN and no infinities, yet a run produces both: a robustness of ``true``
is +inf, a diverged run's states are NaN. Every JSON the project writes (``--json``
outputs, verdict.json, analysis.json, the design in a recording) goes through ``dumps``:
a non-finite number becomes ``null``. The text beside it says why (a verdict's
``message``, a check's ``detail``).
"""

from __future__ import annotations

import json
import math

import numpy as np


def finite(value):
    """``value`` with every non-finite float replaced by None, numpy values as Python's."""
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    if isinstance(value, np.ndarray):
        return finite(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps(value, indent: int | None = 2) -> str:
    return json.dumps(finite(value), indent=indent, allow_nan=False)
