"""The docker-compose file of a scenario: a router, the world, the recorder and one service
per agent, all from the project's image.

``compose_file`` is a pure function, scenario in, YAML text out; ``swarm compose`` writes
its text. The committed ``docker-compose.yml`` and ``docker-compose.secure.yml`` are its
output for the case study (a test compares them byte for byte), so a change to the stack is
made here and the files are made again.

The conventions of every file it writes:

- one image, built from the project's ``Dockerfile`` (target ``runtime``) with the scenario
  designed into its design cache (build argument ``SCENARIOS``) and the package's version
  as its label (``VERSION``), tagged with the scenario's name so that the image of one
  scenario does not stand in for another's;
- the connection settings as environment variables shared by every service (``SWARM_RUN``,
  ``SWARM_MODE``, ``SWARM_CONNECT``), the pace and the scheduling passed on from the host's
  ``SWARM_PACE`` and ``SWARM_SCHEDULING``;
- every service runs the installed package's ``swarm`` command (``swarm router``, ``swarm
  world``, ``swarm record``, ``swarm agent``), not the repository's shells;
- every service under an init, so that ``docker stop``'s SIGTERM reaches the process;
- the router checked healthy (it accepts a TCP connection on its port) before the others
  start, where the compose tool honours ``condition: service_healthy``;
- the verdict and the recording in ``runs/<run id>`` (a bind mount of ``./runs``); in secure
  mode each service mounts only its own certificate directory, read-only.
"""

from __future__ import annotations

import json

from .. import __version__
from .certs import agent_name

__all__ = ["PORT", "RUNS", "compose_file", "image_tag"]

PORT = 7447  # the router's port, inside the stack's network
RUNS = "runs"  # the directory of the project that the world and the recorder write into
WIDTH = 96  # the longest line a wrapped command makes


def image_tag(scenario_path: str) -> str:
    """The image's tag for the scenario at ``scenario_path`` (``scenarios/a/b.toml``: a-b).

    A tag is at most 128 of ``[A-Za-z0-9_.-]``, not starting with ``.`` or ``-``.

    Examples
    --------
    >>> image_tag("scenarios/paper16.toml")
    'paper16'
    >>> image_tag("scenarios/team b/Run 1.toml")
    'team-b-Run-1'
    """
    stem = scenario_path.removeprefix("scenarios/").removesuffix(".toml")
    tag = "".join(c if c.isascii() and (c.isalnum() or c in "_.-") else "-" for c in stem)
    return tag.lstrip(".-")[:128] or "scenario"


def compose_file(s, scenario_path: str, *, secure: bool = False, root: str = ".",
                 run: str | None = None, name: str | None = None) -> str:
    """The docker-compose file that runs scenario ``s`` as containers.

    Parameters
    ----------
    s : Scenario
        The scenario, as loaded (its agents name the services ``agent-<id>``).
    scenario_path : str
        The scenario file's path relative to the project's directory, ``/``-separated, as
        the image holds it (``scenarios/paper16.toml``).
    secure : bool
        Mutual TLS between every service and the router, and the router's access rules from
        the scenario's graph (``docs/security.md``).
    root : str
        The project's directory relative to the compose file's (the build context, and the
        parent of ``./runs``).
    run : str, optional
        The run id, and the directory under ``runs/`` of the verdict and the recording
        (default ``compose``, or ``compose-secure`` with ``secure``).
    name : str, optional
        The compose file's name, for the commands its header gives (default
        ``docker-compose.yml``, or ``docker-compose.secure.yml`` with ``secure``).

    Returns
    -------
    str
        The file's text, YAML, ending in a newline.
    """
    run = run or ("compose-secure" if secure else "compose")
    proto = "tls" if secure else "tcp"
    runs = f"./{RUNS}" if root == "." else f"{root}/{RUNS}"
    out = f"{RUNS}/{run}"
    name = name or ("docker-compose.secure.yml" if secure else "docker-compose.yml")
    lines = _header(s, scenario_path, secure, root, run, out, name)
    lines += [
        "x-image: &image",
        "  build:",
        f"    context: {root}",
        "    target: runtime",
        "    args:",
        "      BASE: ${SWARM_BASE_IMAGE:-python:3.11-slim}",
        f"      SCENARIOS: {scenario_path}",
        f"      VERSION: {__version__}",
        f"  image: swarm-runtime:{image_tag(scenario_path)}",
        "  init: true",
        "  environment:",
        '    PYTHONUNBUFFERED: "1"',
        "    # The connection settings every process of the run reads (a flag would win):",
        f"    SWARM_RUN: {run}",
        "    SWARM_MODE: client",
        f"    SWARM_CONNECT: {proto}/router:{PORT}",
        "    # At most this many times real time (the world's --pace; max: as fast as it goes).",
        "    SWARM_PACE: ${SWARM_PACE:-max}",
        "    # How each process shares the cores (--scheduling): batch (SCHED_BATCH) or inherit.",
        "    SWARM_SCHEDULING: ${SWARM_SCHEDULING:-batch}",
        "",
        "x-swarm: &swarm",
        "  <<: *image",
        "  depends_on:",
        "    router:",
        "      condition: service_healthy",
        "",
        "services:",
    ]

    def certs(name: str) -> list[str]:
        return [f"      - {runs}/certs/{name}:/certs:ro"] if secure else []

    tls = ["--secure", "/certs"] if secure else []
    router = ["swarm", "router", "--listen", f"{proto}/0.0.0.0:{PORT}"]
    if secure:
        router += ["--secure", "/certs", "--scenario", scenario_path, "--run", run]
    # A TCP connection on the router's port (TLS runs on TCP too); a shell line, since
    # podman-compose 1.0.3 garbles the words of a CMD list.
    probe = f"python -c \"import socket; socket.create_connection(('127.0.0.1', {PORT}))\""
    lines += ["  router:", "    <<: *image"]
    lines += (["    volumes:"] + certs("router")) if secure else []
    lines += _command(router)
    lines += ["    healthcheck:",
              *_flow_lines("      test: ", ["CMD-SHELL", probe]),
              "      interval: 1s",
              "      timeout: 5s",
              "      retries: 60",
              ""]
    lines += ["  world:", "    <<: *swarm", "    volumes:", f"      - {runs}:/app/{RUNS}"]
    lines += certs("world")
    lines += _command(["swarm", "world", "--scenario", scenario_path,
                       "--out", out, "--recorder", *tls])
    lines += ["", "  recorder:", "    <<: *swarm", "    volumes:", f"      - {runs}:/app/{RUNS}"]
    lines += certs("recorder")
    lines += _command(["swarm", "record", "--scenario", scenario_path,
                       "--out", f"{out}/recording.mcap", *tls])
    for i in s.agent_ids:
        name = agent_name(i)
        lines += ["", f"  {name}:", "    <<: *swarm"]
        lines += (["    volumes:"] + certs(name)) if secure else []
        lines += _command(["swarm", "agent", "--scenario", scenario_path,
                           "--id", str(i), *tls])
    return "\n".join(lines) + "\n"


def _header(s, scenario_path: str, secure: bool, root: str, run: str, out: str,
            name: str) -> list[str]:
    """The comment that opens the file: what it runs and how."""
    made = f"swarm compose {scenario_path}{' --secure' if secure else ''} --out {name}"
    f = "" if name == "docker-compose.yml" else f" -f {name}"
    text = [
        f"{scenario_path} as containers: a Zenoh router, the world, the recorder and one "
        f"service per agent ({len(s.agents)} agents), from one image."
        + (f" {s.description.rstrip('.')}." if s.description else ""),
        "",
        f"Written by `{made}`: change the scenario or the generator "
        "(swarm_runtime/runtime/compose.py) and write it again, rather than edit this file.",
        "",
    ]
    if secure:
        text += [
            "Secure mode: mutual TLS between every service and the router, and access "
            "control written from the scenario's communication graph (docs/security.md). A "
            "compose file of its own, not an override: podman-compose 1.0.3 appends an "
            "override's command to the base one instead of replacing it. Make the "
            "certificates first (a throwaway CA, one directory per identity under "
            f"{RUNS}/certs), with the plain compose file of the scenario (docker-compose.yml; "
            "a service of this file mounts directories the command has yet to make), then "
            "run the stack:",
            "",
            f"  docker compose run --rm --no-deps world swarm certs {RUNS}/certs "
            f"{scenario_path}",
            f"  docker compose{f} up --exit-code-from world",
            "",
            "(podman-compose takes the same commands.) Each service mounts only its own "
            "directory at /certs, read-only, so no container holds another one's key. Plain "
            "bind mounts: no volume subpaths, and no one-shot service whose exit would end "
            "the stack. The router listens on TLS only.",
        ]
    else:
        text += [f"  docker compose{f} up --exit-code-from world        (or podman-compose, "
                 "the same flags)"]
    text += [
        "",
        "The exit code is then the world's: 0 when every task and observer bound held on a "
        "certified design, 4 when they held on one that is not, 1 when one failed, 3 when "
        "the run was aborted or stopped early (see docs/runtime.md). Without "
        "--exit-code-from, compose exits with the code of the first container to stop, an "
        "agent.",
        "",
        "Every process connects to the router (SWARM_CONNECT, as a client: SWARM_MODE), "
        f"which the others wait for until it is healthy; the run id (SWARM_RUN, {run}) "
        "keeps this run's keys apart. The world writes its verdict, and the recorder its "
        f"recording, to ./{out} (mounted; created if missing). The processes run as the "
        f"image's user swarm (uid 10001), which must be able to write ./{RUNS}. Each "
        "service runs under an init (init: true), which passes `docker stop`'s SIGTERM on: "
        "the world then ends its tick and writes the verdict, the recorder closes its file "
        "with its summary. SWARM_BASE_IMAGE picks the base image (python:3.11-slim unless "
        "set; see Dockerfile).",
    ]
    if root != ".":
        text += ["", f"The project's directory, the build context, is {root}."]
    return [line for paragraph in text for line in _comment(paragraph)]


def _comment(paragraph: str) -> list[str]:
    """A paragraph as ``#`` lines of at most WIDTH characters; a line that starts with two
    spaces (a command) is kept whole."""
    if not paragraph:
        return ["#"]
    if paragraph.startswith("  "):
        return [f"# {paragraph}"]
    lines, line = [], "#"
    for word in paragraph.split(" "):
        if len(line) + 1 + len(word) > WIDTH and line != "#":
            lines.append(line)
            line = "#"
        line += " " + word
    return lines + [line]


def _command(words: list[str]) -> list[str]:
    """``command:`` of a service, a flow list wrapped under its first word."""
    return _flow_lines("    command: ", words)


def _flow_lines(head: str, words: list[str]) -> list[str]:
    """``head`` and a flow list of ``words``, wrapped at WIDTH under the first word; a flag
    stays on the line of its value."""
    units: list[list[str]] = []
    for word in words:
        if units and units[-1][-1].startswith("--") and not word.startswith("--"):
            units[-1].append(word)
        else:
            units.append([word])
    indent = " " * (len(head) + 1)
    lines, line = [], head + "["
    for n, unit in enumerate(units):
        item = ", ".join(json.dumps(w) for w in unit) + ("," if n < len(units) - 1 else "]")
        if len(line) + 1 + len(item) > WIDTH and not line.endswith("["):
            lines.append(line)
            line = indent + item
        else:
            line += ("" if line.endswith("[") else " ") + item
    return lines + [line]
