"""The figures of ``swarm analyze``: the panels of the paper's Fig. 4 for one agent.

Each panel is drawn once (:func:`draw_panels`) and then written in every format asked
for (:func:`save`) and embedded in the HTML report (:func:`embedded`). The labels are
matplotlib mathtext in the paper's notation: the estimate of agent j by agent i is
``\\hat{x}^i_j``, its disagreement ``\\xi^i_j`` and their bounds ``\\delta^i_j`` and
``\\rho^i_j`` (eqs. (12), (13)); a task's smooth estimated robustness is
``\\bar{\\rho}^{\\psi_i}(\\hat{x}_{\\phi_i})`` in its funnel between
``\\rho^{\\max}_{\\psi_i} - \\bar{\\Gamma}_{\\psi_i}(t)`` and ``\\rho^{\\max}_{\\psi_i}``.
Every file name carries the agent (``agent2_fig4a_trajectories.png``), so that the
figures of two agents can share a directory.
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass
from functools import singledispatch
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ...core import stl
from ...core.errors import SwarmError, require
from ..scene import goal_regions, uncertainty_radius

if TYPE_CHECKING:  # matplotlib is the optional extra 'analysis'
    from matplotlib.figure import Figure

__all__ = ["DEFAULT_DPI", "FORMATS", "FigureError", "Panel", "draw_panels", "embedded",
           "formats_from", "predicate_mathtext", "save", "validate_dpi"]

FORMATS = ("png", "svg", "pdf")
DEFAULT_DPI = 200  # a printed column of 3.5 in holds a 6.4 in figure at about 370 dpi
DPI_RANGE = (50, 1200)
FONT_SIZE = 10     # points; the smallest text (legend, agent ids) is 8
WIDTH = 6.4        # inches, every panel: one width, so that the panels line up


class FigureError(SwarmError, ValueError):
    """A figure option (a format, a resolution) that is not one the figures support."""


def formats_from(values) -> tuple[str, ...]:
    """The formats of ``--format``, repeated or comma-separated, in order, once each.

    Parameters
    ----------
    values : iterable of str or None
        ``["png,svg", "pdf"]``; ``None`` or empty gives ``("png",)``.
    """
    out: list[str] = []
    for value in values or ():
        for name in str(value).split(","):
            name = name.strip().lower()
            if name not in FORMATS:
                raise FigureError(f"--format {value!r}: expected {', '.join(FORMATS)} "
                                  "(repeated, or a comma-separated list)")
            if name not in out:
                out.append(name)
    return tuple(out) or ("png",)


def validate_dpi(dpi) -> int:
    """``dpi`` (default :data:`DEFAULT_DPI`), or a FigureError outside :data:`DPI_RANGE`."""
    if dpi is None:
        return DEFAULT_DPI
    lo, hi = DPI_RANGE
    if isinstance(dpi, bool) or not isinstance(dpi, int) or not lo <= dpi <= hi:
        raise FigureError(f"--dpi {dpi!r}: expected a whole number from {lo} to {hi}")
    return dpi


@dataclass
class Panel:
    """One panel of Fig. 4: its figure and what the report says under it."""

    stem: str        # the file name without the format: agent2_fig4a_trajectories
    caption: str     # plain text, as the paper's caption describes the panel
    figure: Figure


# --- mathtext -----------------------------------------------------------------------------

def _math_number(value: float) -> str:
    return f"{value:g}"


def _offset(offset) -> str:
    return rf"[{_math_number(offset[0])}, {_math_number(offset[1])}]^\top"


@singledispatch
def predicate_mathtext(predicate) -> str:
    """A predicate of the STL fragment as mathtext (without the ``$``), in the case
    study's notation: ``\\|\\mathbf{p}_2 - \\mathbf{p}_5\\|^2 \\leq 70.05``."""
    raise TypeError(f"no mathtext for {predicate!r}")


@predicate_mathtext.register
def _(predicate: stl.NormPredicate) -> str:
    a = predicate.agents[0]
    inner = rf"\mathbf{{p}}_{{{a}}}"
    if len(predicate.agents) == 2:
        inner += rf" - \mathbf{{p}}_{{{predicate.agents[1]}}}"
        if any(predicate.offset):
            inner += f" - {_offset(predicate.offset)}"
    else:
        inner += f" - {_offset(predicate.offset)}"
    relation = r"\leq" if predicate.upper else r"\geq"
    return rf"\|{inner}\|^2 {relation} {_math_number(predicate.bound)}"


@predicate_mathtext.register
def _(predicate: stl.LinearPredicate) -> str:
    text = ""
    for agent, component, coefficient in predicate.terms:
        size = abs(coefficient)
        term = ("" if size == 1 else _math_number(size) + r"\,") + \
            f"x_{{{agent},{component + 1}}}"  # x_{i,1}: the paper counts components from 1
        text += (" - " if coefficient < 0 else " + ") + term if text else \
            ("-" if coefficient < 0 else "") + term
    return rf"{text} \geq {_math_number(-predicate.const or 0.0)}"


@predicate_mathtext.register
def _(predicate: stl.Not) -> str:
    return rf"\neg({predicate_mathtext(predicate.predicate)})"


# --- drawing ------------------------------------------------------------------------------

def _used_estimates(d, agent: int) -> list[int]:
    task = d.tasks.get(agent)
    if task is not None and task.estimated:
        return list(task.estimated)
    return sorted(t for (j, t) in d.bounds if j == agent)[:3]


def _figure(plt, height: float):
    fig = plt.figure(figsize=(WIDTH, height), layout="constrained")
    return fig, fig.add_subplot()


def _legend_below(fig, ax, columns: int = 3) -> None:
    """A figure legend under the axes, in the constrained layout: it covers no curve
    and no tick label, whatever the number of entries."""
    handles, labels = ax.get_legend_handles_labels()
    if handles and len(handles) % columns == 0:
        # matplotlib fills a legend column by column; this order reads row by row.
        rows = len(handles) // columns
        order = [r * columns + c for c in range(columns) for r in range(rows)]
        handles, labels = [handles[i] for i in order], [labels[i] for i in order]
    if handles:
        fig.legend(handles, labels, loc="outside lower center",
                   ncols=min(columns, len(handles)), fontsize=FONT_SIZE - 1, frameon=False)


def _legend_or_none(fig, ax, targets, agent: int, columns: int = 3) -> None:
    if targets:
        _legend_below(fig, ax, columns)
    else:  # a robot alone, or one whose task reads no estimate
        ax.text(0.5, 0.5, f"agent {agent} estimates no other agent", ha="center",
                va="center", transform=ax.transAxes)


def _task_window(fig, ax, task, agent: int, times, columns: int) -> None:
    """The task's window T^wdw shaded and the legend under the axes; or, for an agent
    without a task, a line that says so."""
    if task is not None:
        ax.axvspan(*task.window, color="green", alpha=0.08,
                   label=rf"$T^{{\mathrm{{wdw}}}}_{{\phi_{{{agent}}}}}$")
        _legend_below(fig, ax, columns)
    else:
        ax.text(0.5, 0.5, f"agent {agent} has no task", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_xlim(float(times[0]), float(times[-1]))
        ax.set_yticks([])
    ax.set_xlabel("$t$ [s]")


def _intersects(box, others) -> bool:
    return any(box.overlaps(other) for other in others)


def place_agent_labels(fig, ax, points: dict[int, np.ndarray]) -> list:
    """Label every agent's end point with its id where the label covers no other label.

    Each label tries offsets around its point, nearest first, and takes the first whose
    box lies inside the axes and meets no label placed before it and no other agent's
    point; a label moved away from its point gets a thin line back to it. Returns the
    annotations.
    """
    from matplotlib.transforms import Bbox
    fig.canvas.draw()  # the constrained layout fixes the axes before the boxes are read
    renderer = fig.canvas.get_renderer()
    frame = ax.get_window_extent(renderer)
    directions = [(1, 1), (1, -1), (-1, 1), (-1, -1), (1, 0), (-1, 0), (0, 1), (0, -1)]
    # The end points are in the way too: a label on another agent's dot names the wrong one.
    half = 2.5 * fig.dpi / 72
    centres = {a: ax.transData.transform(p) for a, p in points.items()}
    dots = {a: Bbox.from_extents(x - half, y - half, x + half, y + half)
            for a, (x, y) in centres.items()}
    placed: list = []
    annotations = []
    # Crowded points first: they have the fewest free places.
    centre = np.mean(list(points.values()), axis=0)
    order = sorted(points, key=lambda a: float(np.linalg.norm(points[a] - centre)))
    for a in order:
        probe = ax.annotate(str(a), tuple(points[a]), fontsize=FONT_SIZE - 2,
                            textcoords="offset points", ha="center", va="center",
                            xytext=(6, 6), annotation_clip=False)
        offset, box = (6, 6), None
        for radius in (6, 11, 17, 24, 32, 42):
            for dx, dy in directions:
                probe.xyann = (dx * radius, dy * radius)
                candidate = probe.get_window_extent(renderer).padded(1)
                if (frame.contains(candidate.x0, candidate.y0)
                        and frame.contains(candidate.x1, candidate.y1)
                        and not _intersects(candidate, placed)
                        and not _intersects(candidate, [b for o, b in dots.items() if o != a])):
                    offset, box = (dx * radius, dy * radius), candidate
                    break
            if box is not None:
                break
        probe.remove()
        far = max(abs(v) for v in offset) > 6  # a line back to a label moved away
        ann = ax.annotate(str(a), tuple(points[a]), fontsize=FONT_SIZE - 2,
                          textcoords="offset points", ha="center", va="center",
                          xytext=offset, annotation_clip=False,
                          arrowprops={"arrowstyle": "-", "lw": 0.6, "color": "0.4",
                                      "shrinkA": 0, "shrinkB": 2} if far else None)
        ann.set_in_layout(False)  # placed after the layout; it must not move the axes
        placed.append(box if box is not None else ann.get_window_extent(renderer).padded(1))
        annotations.append(ann)
    return annotations


def draw_panels(trace, d, agent: int) -> list[Panel]:
    """The five panels of the paper's Fig. 4 for ``agent``, drawn on the recorded trace.

    Parameters
    ----------
    trace : analyze.Trace
        The recorded arrays: true states (K, n), estimates, disagreements, diagnostics.
    d : the run's design (bounds, funnels, tasks)
    agent : int
        The agent whose estimates and task the panels show.

    Returns
    -------
    list of Panel
        Open matplotlib figures; :func:`close` them when written.
    """
    matplotlib = require("matplotlib", "analysis", "the analysis report's figures")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.artist import Artist
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Patch

    times = trace.times
    targets = _used_estimates(d, agent)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    task = d.tasks.get(agent)
    panels = []
    with plt.rc_context({"font.size": FONT_SIZE, "axes.titlesize": FONT_SIZE,
                         "axes.labelsize": FONT_SIZE, "xtick.labelsize": FONT_SIZE - 1,
                         "ytick.labelsize": FONT_SIZE - 1, "mathtext.fontset": "cm"}):
        # (a) trajectories, estimates and their uncertainty regions, target regions
        fig, ax = _figure(plt, 6.6)
        for a in trace.ids:
            p = trace.X[a]
            ax.plot(p[:, 0], p[:, 1], color="0.6", lw=0.8)
            ax.plot(p[0, 0], p[0, 1], "x", color="0.3", ms=5)
            ax.plot(p[-1, 0], p[-1, 1], "o", color="0.3", ms=3)
        handles: list[Artist] = [Line2D([], [], color="0.6", lw=0.8, label=r"$\mathbf{p}_i(t)$"),
                   Line2D([], [], ls="", marker="x", color="0.3", label=r"$\mathbf{p}_i(0)$"),
                   Line2D([], [], ls="", marker="o", ms=3, color="0.3",
                          label=rf"$\mathbf{{p}}_i({times[-1]:g})$")]
        regions = goal_regions(d)
        for centre, radius in regions:
            ax.add_patch(Circle(centre, radius, color="red", fill=False, lw=1.2))
        if regions:
            handles.append(Patch(fill=False, edgecolor="red", label="target regions"))
        marks = np.linspace(0, len(times) - 1, 6).astype(int)
        for n, target in enumerate(targets):
            est = trace.X_hat[(agent, target)]
            col = colors[(n + 1) % len(colors)]
            handles.append(Line2D([], [], ls="--", color=col, lw=1.2,
                                  label=rf"$\hat{{\mathbf{{p}}}}^{{{agent}}}_{{{target}}}(t)$"))
            delta = d.bounds[(agent, target)].delta
            for k in marks:
                if np.isfinite(est[k, 0]):
                    ax.add_patch(Circle((float(est[k, 0]), float(est[k, 1])),
                                        float(uncertainty_radius(delta(times[k]))),
                                        color=col, alpha=0.15, lw=0))
            ax.plot(est[:, 0], est[:, 1], "--", color=col, lw=1.2)
        if targets:
            handles.append(Patch(color="0.5", alpha=0.3, lw=0,
                                 label=r"$\|\tilde{\mathbf{p}}^{i}_{j}\| < \sqrt{2}\,"
                                       r"\delta^{i}_{j}(t)$"))
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(r"$x_{i,1}$ [m]")
        ax.set_ylabel(r"$x_{i,2}$ [m]")
        ax.set_title(f"(a) trajectories and the estimates of agent {agent}")
        fig.legend(handles=handles, loc="outside lower center", ncols=4,
                   fontsize=FONT_SIZE - 1, frameon=False)
        # The limits that make the aspect equal at the first layout, kept as plain limits:
        # an aspect adjusted at each draw moves them a little at every save (each format
        # lays out at its own resolution), and the same panel would differ from itself.
        fig.canvas.draw()
        ax.set_xlim(*ax.get_xlim())
        ax.set_ylim(*ax.get_ylim())
        ax.set_aspect("auto")
        place_agent_labels(fig, ax, {a: trace.X[a][-1, :2] for a in trace.ids})
        panels.append(Panel(f"agent{agent}_fig4a_trajectories",
                            "(a) State and estimated trajectories; initial states are crosses, "
                            "terminal states dots. The shaded regions are the bounds on the "
                            f"estimation errors of agent {agent}'s estimates guaranteed by the "
                            "k-hop observer; red circles are the target regions of the tasks.",
                            fig))

        # (b) disagreement components against +-rho
        fig, ax = _figure(plt, 3.6)
        for n, target in enumerate(targets):
            col = colors[(n + 1) % len(colors)]
            xi = trace.xi[(agent, target)]
            rho = d.bounds[(agent, target)].rho(times)
            for comp, line in zip(range(min(2, xi.shape[1])), ("-", ":")):
                ax.plot(times, xi[:, comp], line, color=col, lw=1,
                        label=rf"$\xi^{{{agent}}}_{{{target},{comp + 1}}}$")
            ax.plot(times, rho, "--", color=col, lw=1,
                    label=rf"$\pm\rho^{{{agent}}}_{{{target}}}(t)$")
            ax.plot(times, -rho, "--", color=col, lw=1)
        ax.set_xlabel("$t$ [s]")
        ax.set_title(f"(b) disagreement on the estimates of agent {agent}")
        _legend_or_none(fig, ax, targets, agent)
        panels.append(Panel(f"agent{agent}_fig4b_disagreement",
                            f"(b) The disagreement components on the estimates of agent "
                            f"{agent}; dashed: the observer's prescribed performance "
                            "functions rho.", fig))

        # (c) estimation error norm against its bound
        fig, ax = _figure(plt, 3.6)
        for n, target in enumerate(targets):
            col = colors[(n + 1) % len(colors)]
            err = trace.X_hat[(agent, target)][:, :2] - trace.X[target][:, :2]
            ax.plot(times, np.linalg.norm(err, axis=1), color=col,
                    label=rf"$\|\tilde{{\mathbf{{p}}}}^{{{agent}}}_{{{target}}}\|$")
            ax.plot(times, uncertainty_radius(d.bounds[(agent, target)].delta(times)), "--",
                    color=col, label=rf"$\sqrt{{2}}\,\delta^{{{agent}}}_{{{target}}}(t)$")
        ax.set_xlabel("$t$ [s]")
        ax.set_ylabel("[m]")
        ax.set_title(f"(c) norm of the position estimation errors of agent {agent}")
        _legend_or_none(fig, ax, targets, agent, columns=2)
        panels.append(Panel(f"agent{agent}_fig4c_error_norm",
                            f"(c) The norm of agent {agent}'s position estimation errors and "
                            "their bound.", fig))

        # (d) estimated robustness inside its funnel
        fig, ax = _figure(plt, 3.6)
        psi = rf"\psi_{{{agent}}}"
        if task is not None:
            gb = np.array([d.Gamma_bar(agent, t) for t in times])
            ax.plot(times, trace.rho_hat[agent], color=colors[0],
                    label=rf"$\bar{{\rho}}^{{{psi}}}(\hat{{\mathbf{{x}}}}_{{\phi_{{{agent}}}}})$")
            ax.axhline(task.rho_max, ls="--", color="k", lw=1,
                       label=rf"$\rho^{{\max}}_{{{psi}}}$")
            ax.plot(times, task.rho_max - gb, "--", color="0.4", lw=1,
                    label=rf"$\rho^{{\max}}_{{{psi}}} - \bar{{\Gamma}}_{{{psi}}}(t)$")
        _task_window(fig, ax, task, agent, times, columns=4)
        ax.set_title(rf"(d) estimated robustness of $\phi_{{{agent}}}$ in its funnel")
        panels.append(Panel(f"agent{agent}_fig4d_task_funnel",
                            f"(d) The smooth minimum of the estimated robustness of task "
                            f"phi_{agent} in its funnel.", fig))

        # (e) true robustness of each conjunct
        fig, ax = _figure(plt, 3.6)
        if task is not None:
            for n, c in enumerate(task.conjuncts):
                values = [stl.predicate_value(c.predicate, {a: trace.X[a][k] for a in trace.ids})
                          for k in range(len(times))]
                ax.plot(times, values, color=colors[n % len(colors)],
                        label=rf"$\rho^{{\psi_{{{agent},{n + 1}}}}}$: "
                              rf"${predicate_mathtext(c.predicate)}$")
            ax.axhline(0, color="k", lw=0.8)
        _task_window(fig, ax, task, agent, times, columns=2)
        ax.set_title(rf"(e) robustness of the conjuncts of $\phi_{{{agent}}}$ at the true states")
        panels.append(Panel(f"agent{agent}_fig4e_true_robustness",
                            f"(e) The robustness of the conjuncts of task phi_{agent} "
                            "evaluated at the true states.", fig))
    for panel in panels:
        # Laid out once, then kept: the layout solver starts from where the last draw left
        # the axes, so that each save would place them a hair apart from the last.
        panel.figure.canvas.draw()
        panel.figure.set_layout_engine("none")
    return panels


def save(panel: Panel, out: Path, formats=("png",), dpi: int = DEFAULT_DPI) -> list[str]:
    """Write ``panel`` to ``out`` in each format; the file names written."""
    import matplotlib.pyplot as plt
    names = []
    for fmt in formats:
        name = f"{panel.stem}.{fmt}"
        # No date in the file and SVG ids from a fixed salt, not a random one: the same
        # recording gives the same bytes, and a figure under version control changes only
        # when the run does.
        metadata = {"png": {"Software": None}, "svg": {"Date": None},
                    "pdf": {"CreationDate": None}}[fmt]
        with plt.rc_context({"svg.hashsalt": "swarm analyze"}):
            panel.figure.savefig(out / name, format=fmt, dpi=dpi, metadata=metadata)
        names.append(name)
    return names


def embedded(panel: Panel, fmt: str, dpi: int) -> str:
    """The panel as a ``data:`` URI of ``fmt`` (svg or png), for a self-contained page."""
    buffer = io.BytesIO()
    panel.figure.savefig(buffer, format=fmt, dpi=dpi)
    mime = {"svg": "image/svg+xml", "png": "image/png"}[fmt]
    return f"data:{mime};base64,{base64.b64encode(buffer.getvalue()).decode('ascii')}"


def close(panels) -> None:
    import matplotlib.pyplot as plt
    for panel in panels:
        plt.close(panel.figure)
