"""The layers of docs/architecture.md, as the imports have them: the core (the paper's
maths, the protocol, the reference simulator) imports no transport, no process control,
no viewer and nothing of the runtime or the tools."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ("stl", "graph", "design", "feasibility", "laws", "kernels", "dynamics", "node",
        "physics", "faults", "protocol", "scenario", "generate", "sim", "jsonio", "errors",
        "augment", "design_tick", "design_checks", "design_start", "keys", "generate_toml",
        "verdict")
RUNTIME = ("transport", "launcher", "forking", "certs", "security", "design_file", "flags", "cli",
           "report")
# What the core must never import: the network, processes, signals, the OS, the viewers,
# the recording format, and the runtime's own modules and the entry points.
FORBIDDEN = {"zenoh", "subprocess", "socket", "ssl", "threading", "signal", "ctypes", "os",
             "multiprocessing", "cryptography", "rerun", "matplotlib", "mcap", "foxglove",
             "tools", "agent", "world"} | {f"swarm_runtime.{m}" for m in RUNTIME}


def imports_of(path: Path) -> set[str]:
    """Every module a file imports (relative imports of the package made absolute)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # from . import x, from .x import y
                base = "swarm_runtime" + (f".{node.module}" if node.module else "")
                found |= {base} if node.module else {f"{base}.{a.name}" for a in node.names}
            elif node.module:  # (an absolute import always names its module)
                found.add(node.module)
    return found


def forbidden(name: str) -> bool:
    return name in FORBIDDEN or name.split(".")[0] in FORBIDDEN - {"swarm_runtime"}


def files_of(module: str) -> list[Path]:
    """The source files of a module of the package: one file, or a subpackage's files."""
    package = ROOT / "swarm_runtime" / module
    return sorted(package.glob("*.py")) if package.is_dir() else [package.with_suffix(".py")]


@pytest.mark.parametrize("module", CORE)
def test_the_core_imports_no_transport_process_viewer_or_runtime(module):
    for path in files_of(module):
        bad = sorted(n for n in imports_of(path) if forbidden(n))
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


def test_every_module_of_the_package_is_in_one_layer():
    here = ROOT / "swarm_runtime"
    modules = ({p.stem for p in here.glob("*.py")} - {"__init__"}) | {
        p.parent.name for p in here.glob("*/__init__.py")}
    assert modules == set(CORE) | set(RUNTIME), modules ^ (set(CORE) | set(RUNTIME))


def test_the_check_sees_a_forbidden_import(tmp_path):
    """The test above can fail: a relative import of the runtime is caught."""
    bad = tmp_path / "bad.py"
    bad.write_text("from . import transport\nfrom .launcher import up\nimport zenoh.ext\n")
    assert sorted(n for n in imports_of(bad) if forbidden(n)) == [
        "swarm_runtime.launcher", "swarm_runtime.transport", "zenoh.ext"]
