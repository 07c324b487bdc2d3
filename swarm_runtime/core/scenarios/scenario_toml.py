"""A Scenario written back as a scenario file: ``scenario.loads(dumps(s)) == s``.

The layout is the loader's ([scenario], [graph], [[agents]], [[tasks]], [coupling],
[disturbance], [design], [[faults]]); a field left at None is left out, which the loader
reads as None again. Floats are written with ``repr``, which TOML reads back to the same
double, so that a file written here describes the run to the bit (``swarm falsify`` writes
its worst case so).
"""

from __future__ import annotations

import json
import math

from .scenario import Scenario

__all__ = ["dumps"]

# The [scenario] table: every top-level field that is not a table of its own.
_TABLES = ("agents", "edges", "tasks", "coupling", "disturbance", "design", "faults")


def dumps(s: Scenario) -> str:
    """The scenario file of ``s``, as TOML text.

    Examples
    --------
    >>> from swarm_runtime.core.scenarios import scenario
    >>> s = scenario.loads(dumps(scenario.load("scenarios/paper16.toml")))
    >>> s == scenario.load("scenarios/paper16.toml")
    True
    """
    data = s.to_dict()
    lines = ["[scenario]"]
    lines += _pairs({k: v for k, v in data.items() if k not in _TABLES})
    lines += ["", "[graph]", f"edges = {_value(data['edges'])}"]
    for name in ("coupling", "disturbance", "design"):
        lines += ["", f"[{name}]"] + _pairs(data[name])
    for name in ("agents", "tasks", "faults"):
        for entry in data[name]:
            lines += ["", f"[[{name}]]"] + _pairs(entry)
    return "\n".join(lines) + "\n"


def _pairs(table: dict) -> list[str]:
    return [f"{key} = {_value(value)}" for key, value in table.items() if value is not None]


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a JSON string is a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_value(x)}" for k, x in v.items() if x is not None) + "}"
    raise TypeError(f"no TOML form for {type(v).__name__}")  # a schema type not handled
