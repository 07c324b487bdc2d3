"""Every module, object and file of the package that the docs, the Dockerfile, the compose
files and CI name exists: a move in the package cannot leave them pointing at nothing."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FILES = sorted([ROOT / "README.md", ROOT / "Dockerfile", ROOT / ".ci" / "containers",
                *ROOT.glob("docker-compose*.yml"), *(ROOT / "docs").glob("*.md")])


def dotted_names(text: str) -> set[str]:
    """``swarm_runtime.a.b`` names, and ``from swarm_runtime[.a] import x, y`` as a.x, a.y."""
    names = set(re.findall(r"\bswarm_runtime(?:\.\w+)+", text))
    for module, what in re.findall(r"from (swarm_runtime(?:\.\w+)*) import ([\w, ]+)", text):
        names |= {f"{module}.{n.strip()}" for n in what.split(",") if n.strip()}
    return names


def resolves(name: str) -> bool:
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for attribute in parts[cut:]:
            if not hasattr(obj, attribute):
                try:  # a submodule not imported by its package
                    obj = importlib.import_module(f"{obj.__name__}.{attribute}")
                except (ImportError, AttributeError):
                    return False
            else:
                obj = getattr(obj, attribute)
        return True
    return False


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_package_name_in_the_docs_and_the_build_exists(path):
    text = path.read_text()
    missing = sorted(n for n in dotted_names(text) if not resolves(n))
    assert not missing, f"{path.relative_to(ROOT)} names {missing}"
    files = set(re.findall(r"\bswarm_runtime/[\w/]+\.py\b", text))
    assert not sorted(f for f in files if not (ROOT / f).exists())


def test_the_check_sees_a_name_that_moved():
    assert resolves("swarm_runtime.core.verdict.Verdict")
    assert resolves("swarm_runtime.tools.recorder")
    assert not resolves("swarm_runtime.verdict.Verdict")
    assert not resolves("swarm_runtime.core.kernels.no_such_kernel")
    assert dotted_names("from swarm_runtime import kernels; x") == {"swarm_runtime.kernels"}
