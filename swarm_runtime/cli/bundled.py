"""The scenario files the package carries: ``swarm_runtime/scenarios/*.toml``, which the
repository's ``scenarios/`` links to. ``swarm scenario NAME`` writes one out, and the
commands whose scenario is optional (``swarm certs``) default to the case study's."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from ..core.errors import ScenarioError

__all__ = ["CASE_STUDY", "describe", "names", "path"]

CASE_STUDY = "paper16"  # the paper's 16-robot case study


def _folder() -> Path:
    # A package installed from a wheel, or in place, is a folder on disk (never a zip).
    return Path(str(resources.files("swarm_runtime").joinpath("scenarios")))


def names() -> tuple[str, ...]:
    """The bundled scenarios' names, sorted (``paper16``, ``paper16-faults``, ...)."""
    folder = _folder()
    if not folder.is_dir():
        return ()
    return tuple(sorted(p.stem for p in folder.glob("*.toml")))


def path(name: str) -> Path:
    """The file of the bundled scenario ``name``; a ScenarioError naming the known ones
    for any other name."""
    if name not in names():
        raise ScenarioError(f"no bundled scenario {name!r}; the package has "
                            f"{', '.join(names()) or 'none'}")
    return _folder() / f"{name}.toml"


def describe(name: str) -> str:
    """The ``description`` of a bundled scenario's ``[scenario]`` table ("" if none)."""
    with open(path(name), "rb") as f:
        table = tomllib.load(f).get("scenario", {})
    text = table.get("description", "")
    return text if isinstance(text, str) else ""
