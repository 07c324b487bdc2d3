"""The layers of docs/architecture.md, as the imports have them.

``swarm_runtime.core`` (the paper's maths, the protocol, the reference simulator) imports
no transport, no process control, no OS module, no viewer and nothing above it. Above it,
``runtime``, then ``tools``, then ``cli``: each imports only from its own layer and the
ones below. The repository's shells (``agent/``, ``world/``, ``tools/``) only call into
the package."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "swarm_runtime"
LAYERS = ("core", "runtime", "tools", "cli")  # bottom to top
# What the core must never import: the network, processes, signals, the OS, the viewers
# and the recording format.
CORE_FORBIDDEN = {"zenoh", "subprocess", "socket", "ssl", "threading", "signal", "ctypes", "os",
                  "multiprocessing", "cryptography", "rerun", "matplotlib", "mcap", "foxglove",
                  "tools", "agent", "world"}


def module_of(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    """Every module a file imports, relative imports made absolute."""
    package = module_of(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # from . import x, from ..core.x import y
                base = ".".join(package[:len(package) - node.level + 1]
                                + ([node.module] if node.module else []))
                found |= {base} if node.module else {f"{base}.{a.name}" for a in node.names}
            elif node.module:  # (an absolute import always names its module)
                found.add(node.module)
                if node.module == "swarm_runtime":  # from swarm_runtime import cli
                    found |= {f"swarm_runtime.{a.name}" for a in node.names}
    return found


def layer_of(module: str) -> str | None:
    """The layer of a module of the package (None for the package's own __init__)."""
    parts = module.split(".")
    return parts[1] if parts[0] == "swarm_runtime" and len(parts) > 1 else None


def violations(path: Path) -> list[str]:
    """The imports of a file of the package that break the layering."""
    own = layer_of(module_of(path))
    allowed = set(LAYERS[:LAYERS.index(own) + 1]) if own else set()
    bad = []
    for name in sorted(imports_of(path)):
        if name.startswith("swarm_runtime."):
            if layer_of(name) not in allowed and name != "swarm_runtime.__version__":
                bad.append(name)
        elif own == "core" and name.split(".")[0] in CORE_FORBIDDEN:
            bad.append(name)
    return bad


def package_files() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", package_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_module_imports_only_its_layer_and_below(path):
    assert not violations(path), f"{path.relative_to(ROOT)} imports {violations(path)}"


def test_every_module_of_the_package_is_in_one_layer():
    loose = [p.name for p in PACKAGE.glob("*.py") if p.name != "__init__.py"]
    layers = sorted(p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists())
    assert not loose and layers == sorted(LAYERS), (loose, layers)


@pytest.mark.parametrize("shell", ["agent", "world", "tools"])
def test_the_shells_only_call_into_the_package(shell):
    for path in sorted((ROOT / shell).glob("*.py")):
        names = imports_of(path) - {"sys"}
        assert all(n.startswith("swarm_runtime.") for n in names), (path.name, names)
        assert len(path.read_text().splitlines()) <= 10, f"{path.name} is not a thin shell"


def test_the_check_sees_a_forbidden_import(tmp_path, monkeypatch):
    """The test above can fail: a relative import upwards, and zenoh in the core."""
    core = tmp_path / "swarm_runtime" / "core"
    core.mkdir(parents=True)
    bad = core / "bad.py"
    bad.write_text("from ..runtime import transport\nfrom .laws import x\nimport zenoh.ext\n"
                   "from ..cli.report import print_run\n")
    monkeypatch.setitem(globals(), "ROOT", tmp_path)
    assert violations(bad) == ["swarm_runtime.cli.report", "swarm_runtime.runtime", "zenoh.ext"]


def import_graph() -> dict[str, set[str]]:
    """Module -> the package's modules it imports (deferred imports in functions too)."""
    modules = {module_of(p): p for p in package_files()}
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        edges = set()
        for name in imports_of(path):
            while name not in modules and "." in name:  # swarm_runtime.core.stl.parse_formula
                name = name.rsplit(".", 1)[0]
            if name in modules and name != module:
                edges.add(name)
        graph[module] = edges
    return graph


def test_no_module_imports_itself_through_others():
    """No import circle, not even one closed by an import deferred into a function: each
    module can be read after the ones it imports."""
    import networkx as nx
    graph = nx.DiGraph([(a, b) for a, targets in import_graph().items() for b in targets])
    circles = sorted(nx.simple_cycles(graph), key=len)
    assert not circles, f"import circles: {circles[:3]}"


def test_the_import_graph_sees_a_deferred_import():
    """The graph above reads imports inside functions: laws' FunnelBank, which
    joint imports, and a deferred one of the cli."""
    graph = import_graph()
    assert "swarm_runtime.core.laws" in graph["swarm_runtime.core.design.joint"]
    assert "swarm_runtime.runtime.certs" in graph["swarm_runtime.cli.commands"]


# Inside the core, bottom to top (docs/architecture.md): each group imports only from its
# own group and the ones below. The funnel records sit below the laws that read them, and
# the design procedure above the simulator, whose runs its tick search watches.
CORE_GROUPS = (
    ("errors", "jsonio", "graph", "stl", "faults"),   # the basics
    ("scenarios", "wire", "verdict"),                 # what is read and written
    ("records",),                                     # what a design is
    ("kernels", "laws", "dynamics"),                  # the paper's laws and the plant
    ("node", "physics", "sim"),                       # the simulator
    ("design",),                                      # the design procedure
    ("falsify",),                                     # the searches over designs
)


def core_group(module: str) -> int | None:
    parts = module.split(".")
    if parts[:2] != ["swarm_runtime", "core"] or len(parts) < 3:
        return None
    for level, names in enumerate(CORE_GROUPS):
        if parts[2] in names:
            return level
    raise AssertionError(f"{module} is in no group of CORE_GROUPS")


def core_files() -> list[Path]:
    return sorted(p for p in (PACKAGE / "core").rglob("*.py") if p.name != "__init__.py"
                  or p.parent != PACKAGE / "core")


def upward(module: str, imported: set[str]) -> list[str]:
    """The modules of ``imported`` in a core group above ``module``'s."""
    own = core_group(module)
    assert own is not None, f"{module} is not in the core"
    return sorted(name for name in imported
                  if (level := core_group(name)) is not None and level > own)


@pytest.mark.parametrize("path", core_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_core_module_imports_only_its_group_and_below(path):
    above = upward(module_of(path), imports_of(path))
    assert not above, f"{path.relative_to(ROOT)} imports {above} from a group above its own"


def test_the_core_grouping_sees_an_import_from_above():
    """The check above fails on a law that imports the design, and not on the design's
    tick search importing the simulator."""
    assert upward("swarm_runtime.core.laws", {"swarm_runtime.core.design.tick",
                                              "swarm_runtime.core.kernels"}) \
        == ["swarm_runtime.core.design.tick"]
    assert upward("swarm_runtime.core.design.tick", {"swarm_runtime.core.sim"}) == []
