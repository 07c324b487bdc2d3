"""A Foxglove layout for a scenario's recordings and live runs (``swarm layout FILE``).

Built with the Foxglove SDK's layout types (``foxglove.layouts``), on the recording's
topics (``recording.py``), which carry no run id, so one layout serves every run of
the scenario. On the left, the 3D panel: ``/world/scene`` (robots, links, target regions,
uncertainty discs) and ``/world/poses``, from above. On the right, two tabs:

- **tasks**: every task's normalised funnel error e_i = (rho_hat - rho_max) / Gamma_bar,
  which the controller keeps in (-1, 0) (the plot's range); below it, one plot per task of
  rho_hat in its funnel [rho_max - Gamma_bar, rho_max], with the true robustness;
- **observers**: for each estimate a task reads, max |xi| / rho (the disagreement against
  its bound, below 1 while eq. (13) holds) and max |x~| / delta (the estimation
  error against its bound, below 1 while eq. (12) holds: Theorem 1).

``docs/foxglove/paper16.json`` is the case study's layout; a test keeps it equal to what
this module builds.
"""

from __future__ import annotations

import json

import numpy as np

from ..core.errors import require

GRID_COLUMNS = 4  # task plots per row


def _series(fl, path: str, label: str, color: str | None = None, dashed: bool = False):
    return fl.PlotSeries(value=path, label=label, color=color,
                         line_style="dashed" if dashed else None)


def _task_plot(fl, agent: int):
    topic = f"/derived/task/{agent}"
    return fl.PlotPanel(title=f"phi_{agent}: rho_hat in its funnel", config=fl.PlotConfig(
        paths=[_series(fl, f"{topic}.rho_hat", "rho_hat", "#1f77b4"),
               _series(fl, f"{topic}.rho_true", "rho (true)", "#2ca02c"),
               _series(fl, f"{topic}.rho_max", "rho_max", "#d62728", dashed=True),
               _series(fl, f"{topic}.funnel_lower", "rho_max - Gamma_bar", "#d62728",
                       dashed=True)],
        show_legend=False))


def _rows(fl, panels: list, columns: int):
    rows = [panels[i:i + columns] for i in range(0, len(panels), columns)]
    return fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(content=p) for p in row])) for row in rows])


def layout(design):
    """The Foxglove layout (``foxglove.layouts.Layout``) of ``design``'s scenario."""
    fl = require("foxglove.layouts", "viz", "the Foxglove layout")
    s = design.scenario
    start = np.array([a.x0[:2] for a in s.agents], dtype=float)
    centre = np.round(start.mean(axis=0), 2) + 0.0  # + 0.0: no -0.0 in the file
    extent = round(float(np.max(np.ptp(start, axis=0))), 2) if len(start) > 1 else 1.0
    scene = fl.ThreeDeePanel(title="swarm", config=fl.ThreeDeeConfig(
        fixed_frame="world",
        camera_state=fl.ThreeDeeCameraState(perspective=False, phi=0.0,
                                            distance=round(2.5 * extent + 5, 2),
                                            target=(float(centre[0]), float(centre[1]), 0.0)),
        topics={"/world/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                "/world/poses": fl.BaseRendererPosesTopicSettings(visible=True, type="arrow")}))
    tasks = sorted(design.tasks)
    errors = fl.PlotPanel(title="e_i = (rho_hat - rho_max) / Gamma_bar: kept in (-1, 0)",
                          config=fl.PlotConfig(
        paths=[_series(fl, f"/derived/task/{i}.e", f"phi_{i}") for i in tasks],
        min_y_value=-1.0, max_y_value=0.0, show_legend=True, legend_display="left"))
    task_tab = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=1, content=errors),
        fl.SplitItem(proportion=2, content=_rows(fl, [_task_plot(fl, i) for i in tasks],
                                                   GRID_COLUMNS))])
    read = sorted(p for p, b in design.bounds.items() if b.used_by)

    def ratio_plot(field: str, title: str):
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[_series(fl, f"/derived/estimate/{i}/{j}.{field}", f"x^{i}_{j}")
                   for i, j in read],
            min_y_value=0.0, max_y_value=1.0, show_legend=True, legend_display="left"))
    observer_tab = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=ratio_plot("max_xi_over_rho",
                                        "max |xi| / rho: the disagreement in its funnel (< 1)")),
        fl.SplitItem(content=ratio_plot("max_error_over_delta",
                                        "max |x~| / delta: the estimation error bound (< 1)"))])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=scene),
        fl.SplitItem(proportion=3, content=fl.TabContainer(tabs=[
            fl.TabItem(title="tasks", content=task_tab),
            fl.TabItem(title="observers", content=observer_tab)]))]))


def layout_json(design) -> str:
    """The layout as the JSON text that Foxglove imports (indented, for readable diffs)."""
    return json.dumps(json.loads(layout(design).to_json()), indent=1) + "\n"
