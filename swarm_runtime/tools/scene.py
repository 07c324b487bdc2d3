"""What a viewer draws of a tick: robots, links, target regions and uncertainty regions.

``Scene.update`` builds the tick's ``foxglove.SceneUpdate`` (Foxglove's 3D panel), as JSON
with Foxglove's field names; the recorder writes it on ``/world/scene``, and the live
Foxglove view serves what the recorder writes. Its entities, each replaced at every tick:

- ``robots``: a sphere and a label per robot; a robot whose agent is lost (killed or
  paused, ``down``) is drawn pale;
- ``links``: the communication links and the task graph's edges (blue), between the
  robots' current positions. A link is grey while it delivers, red at a tick at which a
  link fault (dropped, partitioned or lost) keeps a message from one end to the other, and
  amber while one is delayed: the same deterministic schedule as the agents' link layer
  (``faults.LinkSchedule``), with the faults of the scenario and those injected into the
  running swarm (``add_fault``);
- ``targets``: the target regions of the tasks' goal predicates (red discs);
- ``x^i_j``, for each estimate that a task reads: a disc at agent i's estimate of agent j,
  of radius sqrt(2) delta(t), where agent j is while the observer's bound |x~| <= delta
  holds (per coordinate; the paper's Fig. 4a; orange).

``goal_regions`` and ``uncertainty_radius`` are shared with the Rerun view.
"""

from __future__ import annotations

import math

import numpy as np

from ..core import stl
from ..core.faults import Fault, schedule_for

ROBOT_SIZE = 0.16    # [m] sphere diameter
FLAT = 0.01          # [m] the height of a disc
GREY, BLUE = (0.6, 0.6, 0.6, 0.8), (0.2, 0.4, 0.9, 0.9)
CUT, DELAYED = (0.9, 0.1, 0.1, 1.0), (0.95, 0.65, 0.0, 1.0)
LOST = (0.75, 0.75, 0.75, 0.6)
RED, ORANGE, WHITE = (0.86, 0.16, 0.16, 0.25), (0.95, 0.55, 0.1, 0.2), (1.0, 1.0, 1.0, 1.0)
ROBOT = (0.1, 0.1, 0.1, 1.0)


def goal_regions(design) -> list[tuple[tuple[float, float], float]]:
    """(centre, radius) of every goal predicate ``|p_i - c|^2 <= r^2`` of the design's tasks."""
    regions = []
    for task in design.tasks.values():
        for c in task.conjuncts:
            base = c.predicate.predicate if isinstance(c.predicate, stl.Not) else c.predicate
            if isinstance(base, stl.NormPredicate) and len(base.agents) == 1 and c.kind == "upper":
                regions.append(((float(base.offset[0]), float(base.offset[1])),
                                math.sqrt(base.bound)))
    return regions


def uncertainty_radius(delta):
    """Where agent j is around x^i_j while |x~| <= delta holds per coordinate (Fig. 4a)."""
    return math.sqrt(2) * np.asarray(delta)


def _color(rgba) -> dict:
    r, g, b, a = rgba
    return {"r": r, "g": g, "b": b, "a": a}


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> dict:
    return {"position": {"x": x, "y": y, "z": z},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _point(p) -> dict:
    return {"x": float(p[0]), "y": float(p[1]), "z": 0.0}


def _disc(centre, radius: float, rgba) -> dict:
    return {"pose": _pose(float(centre[0]), float(centre[1])),
            "size": {"x": 2 * radius, "y": 2 * radius, "z": FLAT},
            "bottom_scale": 1.0, "top_scale": 1.0, "color": _color(rgba)}


def _entity(entity_id: str, stamp: dict, **primitives) -> dict:
    entity = {"timestamp": stamp, "frame_id": "world", "id": entity_id,
              "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": []}
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                 "models"):
        entity[kind] = primitives.get(kind, [])
    return entity


def _line_list(edges, x: dict, rgba, thickness: float) -> dict:
    points = [_point(x[a][:2]) for edge in edges for a in edge]
    return {"type": 2, "pose": _pose(), "thickness": thickness, "scale_invariant": True,
            "points": points, "color": _color(rgba), "colors": [], "indices": []}


class Scene:
    """The parts of a scenario's scene that do not change in a run, and the tick's update."""

    def __init__(self, design):
        s = design.scenario
        self.design = design
        self.ids = list(s.agent_ids)
        self.comm_edges = sorted(tuple(sorted(e)) for e in s.comm_graph().edges)
        self.task_edges = sorted(tuple(sorted(e)) for e in s.task_graph().edges
                                 if e[0] != e[1])
        self.targets = [_disc(c, r, RED) for c, r in goal_regions(design)]
        self.read = sorted(p for p, b in design.bounds.items() if b.used_by)
        self.schedule = schedule_for(s)

    def add_fault(self, fault: Fault) -> None:
        """A link fault injected into the running swarm (``swarm fault``), from its tick on."""
        self.schedule.add(fault)

    def link_states(self, tick: int) -> dict[str, list[tuple[int, int]]]:
        """The communication links at ``tick``: "cut" where a message of either end does
        not arrive, "delayed" where one arrives late, "up" otherwise."""
        states: dict[str, list[tuple[int, int]]] = {"up": [], "cut": [], "delayed": []}
        for a, b in self.comm_edges:
            got = (self.schedule.delivery(a, b, tick), self.schedule.delivery(b, a, tick))
            state = ("cut" if None in got else
                     "delayed" if any(k is not None and k < tick for k in got) else "up")
            states[state].append((a, b))
        return states

    def update(self, ns: int, t: float, x: dict, estimates: dict, tick: int | None = None,
               down=()) -> dict:
        """The SceneUpdate of the tick at ``ns`` nanoseconds (time ``t``, lockstep ``tick``):
        true states ``x`` (agent -> state), the agents' estimates (agent -> {target: x^i_j})
        and the agents that are lost (``down``)."""
        stamp = {"sec": ns // 10**9, "nsec": ns % 10**9}
        spheres, texts = [], []
        for a in self.ids:
            px, py = float(x[a][0]), float(x[a][1])
            spheres.append({"pose": _pose(px, py), "color": _color(LOST if a in down else ROBOT),
                            "size": {"x": ROBOT_SIZE, "y": ROBOT_SIZE, "z": ROBOT_SIZE}})
            texts.append({"pose": _pose(px, py, ROBOT_SIZE), "billboard": True,
                          "font_size": 14.0, "scale_invariant": True, "color": _color(WHITE),
                          "text": str(a)})
        links = self.link_states(tick) if tick is not None else {"up": self.comm_edges}
        lines = [_line_list(links["up"], x, GREY, 1.5)]
        lines += [_line_list(links[state], x, rgba, 3.0)
                  for state, rgba in (("cut", CUT), ("delayed", DELAYED)) if links.get(state)]
        if self.task_edges:
            lines.append(_line_list(self.task_edges, x, BLUE, 3.0))
        entities = [_entity("robots", stamp, spheres=spheres, texts=texts),
                    _entity("links", stamp, lines=lines),
                    _entity("targets", stamp, cylinders=self.targets)]
        for (i, j) in self.read:
            est = estimates.get(i, {}).get(j)
            if est is not None:
                radius = float(uncertainty_radius(self.design.bounds[(i, j)].delta(t)))
                entities.append(_entity(f"x^{i}_{j}", stamp, cylinders=[
                    _disc(np.asarray(est)[:2], radius, ORANGE)]))
        return {"deletions": [], "entities": entities}
