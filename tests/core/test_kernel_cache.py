"""numba's cache of the kernels is keyed by the package's sources (``kernels.cache_directory``).

numba checks a cached function against its own file only, so a kernel compiled with a
callee from another file would keep the callee's old machine code after that file changed.
Here a copy of the package, cached in a directory of the test's own, is run in fresh
processes: compiled the first time, loaded the second, and after an edit of the coupling
(plant.py), which Dormand-Prince (dopri5.py) calls, compiled again with the edit.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import swarm_runtime.core.kernels as kernels

TESTS = Path(__file__).resolve().parents[1]

# In a fresh process: one tick of two robots 1 m apart under the coupling alone (gain 1,
# eps 1: they close at 2 d / (d + 1) m/s), and what numba's dispatcher says of its cache.
RUN = """
import json, sys
import numpy as np
sys.path[:0] = [sys.argv[1], sys.argv[2]]
import kernels
from kernel_groups import groups
law, plant, monitor, state = groups(2, gain=1.0, eps=1.0, kernels=kernels)
X = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
x, status = kernels.INTEGRATORS["dopri5"](X, 0.0, 0.01, 10, law, plant, monitor, state,
                                          kernels.contract.Options())
f = kernels.dopri5.advance_dopri5
print(json.dumps({"d": x[1, 0] - x[0, 0], "status": int(status), "cache": str(kernels.CACHE),
                  "hits": sum(f.stats.cache_hits.values()),
                  "misses": sum(f.stats.cache_misses.values())}))
"""


def run(root: Path, cache: Path) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    out = subprocess.run([sys.executable, "-c", RUN, str(root), str(TESTS)], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.splitlines()[-1])


@pytest.mark.ci  # three processes, two of them compiling Dormand-Prince: about a minute
def test_an_edit_in_one_kernel_file_recompiles_its_callers(tmp_path):
    package = tmp_path / "src" / "kernels"
    shutil.copytree(Path(kernels.__file__).parent, package,
                    ignore=shutil.ignore_patterns("__pycache__"))
    cache = tmp_path / "cache"

    first = run(package.parent, cache)
    assert first["status"] == 0 and first["misses"] == 1 and first["hits"] == 0
    assert Path(first["cache"]).parent == cache
    assert Path(first["cache"]).name == f"kernels-{kernels.source_digest(package)[:16]}"
    assert any(Path(first["cache"]).rglob("dopri5.advance_dopri5-*.nbi"))

    again = run(package.parent, cache)
    assert again == {**first, "hits": 1, "misses": 0}  # loaded, not compiled

    # Double the coupling's gain, in plant.py only: the robots close faster.
    plant = package / "plant.py"
    line = "        out[i, 0] = sign * gains[i] * fx[i]\n"
    source = plant.read_text()
    assert source.count(line) == 1
    plant.write_text(source.replace(line, line.replace("sign *", "2.0 * sign *")))

    edited = run(package.parent, cache)
    assert edited["cache"] != first["cache"]
    assert edited["misses"] == 1 and edited["hits"] == 0
    # x: d' = -2 k d / (d + 1) now has 2 k in x, so the gap closes faster than before
    assert edited["d"] < first["d"] - 1e-3, (first["d"], edited["d"])
    assert sorted(p.name for p in cache.iterdir()) == sorted(
        [Path(first["cache"]).name, Path(edited["cache"]).name])


def test_the_caches_of_older_sources_are_the_stale_ones(tmp_path, monkeypatch):
    """swarm warm removes them: beside the current cache in the package's own directory,
    but not in a NUMBA_CACHE_DIR that other checkouts may share."""
    for name in ("kernels-0123", "kernels-4567", "other"):
        (tmp_path / name).mkdir()
    (tmp_path / "kernels-89ab").write_text("a file, not a cache")
    current = tmp_path / "kernels-4567"
    monkeypatch.setattr(kernels.numba_config, "CACHE_DIR", "")
    assert kernels.stale_caches(current) == [tmp_path / "kernels-0123"]
    monkeypatch.setattr(kernels.numba_config, "CACHE_DIR", str(tmp_path))
    assert kernels.stale_caches(current) == []
