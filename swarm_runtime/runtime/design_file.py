"""One design per run: the designed laws as a file that every process of the run loads.

``swarm up`` designs the scenario once and writes ``design.bin`` into the run directory;
the world and every agent load it instead of designing again (which cost each of them
1-4 s of CPU at start-up, all at once, on two cores). The file is:

    one line of JSON: {"format", "version", "scenario_sha256", "code_sha256"}
    the pickled ``Design``

A process refuses a file whose format or version it does not know, whose scenario digest
is not that of the scenario it was given (after its command-line overrides), or whose
code digest is not that of its own design code: a design made by other code, or for
another scenario, is not the design of this run. The file is written by the run's own
supervisor into the run directory and is trusted like the code is (it is a pickle).

A design cache keeps the designs already made: ``DIR/<scenario digest>.bin``, in the same
format. ``SWARM_DESIGNS`` names DIR; unset, it is the user's cache directory
(``$XDG_CACHE_HOME`` or ``~/.cache``, then ``swarm-runtime/designs``); set to the empty
string, there is none. The swarm commands and a process given no ``--design`` look there
first, and a design made here is written there (when it can be), so a scenario is designed
once, not at every ``swarm up`` or ``swarm sim``: the worst-case Step C check alone takes seconds.
An entry made by other design code is stale (its code digest differs) and is designed
again. ``swarm design FILE --save DIR`` fills a cache on purpose: the container image
designs its scenarios when it is built, so its processes need neither the design's
optimiser (scipy) nor the seconds of CPU that each design costs at start-up.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from pathlib import Path

from ..core.errors import SwarmError
from .files import write_atomic

FORMAT = "swarm-runtime design"
VERSION = 1
NAME = "design.bin"
MAX_HEADER = 4096
CACHE_ENV = "SWARM_DESIGNS"  # a design cache directory (``swarm design FILE --save DIR``)

# The code that decides a design: every module of the core (the design, the laws, the
# kernels, the simulator that the start speed runs, the fault schedule that the tick rule
# reads, the scenario format), so that a change anywhere in it makes old files stale.
_DESIGN_CODE = Path(__file__).resolve().parents[1] / "core"


class DesignFileError(SwarmError):
    """A design file that this process cannot take as the design of its run."""


def scenario_digest(s) -> str:
    """SHA-256 of the effective scenario (the loader's canonical dictionary)."""
    text = json.dumps(s.to_dict(), sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def code_digest() -> str:
    """SHA-256 of the design code of this installation."""
    h = hashlib.sha256()
    for path in sorted(_DESIGN_CODE.rglob("*.py")):  # every module, in path order
        h.update(path.relative_to(_DESIGN_CODE).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def save(d, s, path: str | Path) -> Path:
    """Write design ``d`` of scenario ``s`` (as loaded, before the design changed its tick)
    to ``path``, atomically: a reader sees the whole file or none."""
    path = Path(path)
    header = {"format": FORMAT, "version": VERSION,
              "scenario_sha256": scenario_digest(s), "code_sha256": code_digest()}

    def write(f) -> None:
        f.write(json.dumps(header).encode() + b"\n")
        pickle.dump(d, f, protocol=pickle.HIGHEST_PROTOCOL)
    return write_atomic(path, write)


def load(path: str | Path, s):
    """The design stored at ``path``, if it was made for scenario ``s`` by this code."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            line = f.readline(MAX_HEADER)
            try:
                header = json.loads(line)
            except ValueError:
                header = None
            if not isinstance(header, dict) or header.get("format") != FORMAT:
                raise DesignFileError(f"--design {path}: not a swarm-runtime design file")
            if header.get("version") != VERSION:
                raise DesignFileError(f"--design {path}: design file version "
                                      f"{header.get('version')!r}, this code reads {VERSION}")
            if header.get("scenario_sha256") != scenario_digest(s):
                raise DesignFileError(f"--design {path}: the design is for another scenario "
                                      f"than {s.name!r} as given here (its digest differs); "
                                      "design this scenario again")
            if header.get("code_sha256") != code_digest():
                raise DesignFileError(f"--design {path}: the design was made by other design "
                                      "code than this installation's; design it again")
            try:
                d = pickle.load(f)
            except Exception as exc:  # a damaged pickle raises almost anything
                raise DesignFileError(f"--design {path}: damaged design file "
                                      f"({type(exc).__name__})") from None
    except OSError as exc:
        raise DesignFileError(f"--design {path}: cannot read it: {exc.strerror}") from None
    from ..core.design import Design
    if not isinstance(d, Design):
        raise DesignFileError(f"--design {path}: the file holds no design")
    return d


def cached_path(s, cache: str | Path) -> Path:
    """Where the design cache ``cache`` keeps the design of scenario ``s``."""
    return Path(cache) / f"{scenario_digest(s)}.bin"


def cache_dir() -> Path | None:
    """The design cache: ``SWARM_DESIGNS``, else the user's cache directory; None when
    ``SWARM_DESIGNS`` is set to the empty string."""
    named = os.environ.get(CACHE_ENV)
    if named is not None:
        return Path(named) if named else None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "swarm-runtime" / "designs"


def design_for(s, path: str | Path | None, verify: bool = True):
    """The run's design: loaded from ``path`` when given, else from the design cache
    (``cache_dir``) when it holds this scenario's design, else designed here and, when
    ``verify`` (a full design), written to the cache."""
    if path:
        return load(path, s)
    cache = cache_dir()
    stale = ""
    if cache is not None and cached_path(s, cache).is_file():
        try:
            return load(cached_path(s, cache), s)
        except DesignFileError as exc:  # made by other code, or damaged: design it again
            stale = f" (its entry cannot serve: {str(exc).split(': ', 1)[-1]})"
    from ..core.design import design
    try:
        d = design(s, verify=verify)
    except ModuleNotFoundError as exc:
        where = (f"the design cache {cache} holds no design of it{stale}" if cache
                 else "no --design file was given")
        raise DesignFileError(
            f"cannot design scenario {s.name!r} (as given, with any command-line overrides) "
            f"here: {where}, and designing needs "
            f"{exc.name}, which this installation leaves out. Design it where the full "
            f"package is installed (swarm design FILE --save DIR) and give this process the "
            f"cache (SWARM_DESIGNS=DIR), or, in the container image, add the scenario to "
            f"the build argument SCENARIOS") from None
    if verify and cache is not None:
        try:
            cache.mkdir(parents=True, exist_ok=True)
            save(d, s, cached_path(s, cache))
        except OSError:
            pass  # a cache that cannot be written (read-only image, full disk) only costs time
    return d
