"""``report.html``: the analysis of a recording on one self-contained page.

The page holds what ``report.md`` and ``analysis.json`` hold (the tasks, the estimates,
the links, the decisions and the faults) and the figures as ``data:`` URIs, with no
script, stylesheet, font or image fetched from anywhere: it can be mailed or archived
alone. Every text that comes from the recording (the scenario's name, the formulas, the
faults' descriptions, the notes) is escaped.

The rows of the tables are built here once (:func:`task_rows`, :func:`estimate_rows`,
:func:`fault_summary`) and ``report.md`` prints the same rows.
"""

from __future__ import annotations

from html import escape
from pathlib import Path

from .records import Analysis, BrokenBound, FaultAnalysis

__all__ = ["estimate_rows", "fault_summary", "bound_summary", "html_report", "task_rows",
           "verdict_text"]

TASK_HEADER = ("task", "formula", "window", "least robustness in the window", "satisfied")
ESTIMATE_HEADER = ("estimate", "used by", "max abs(x~)/delta", "first break",
                   "max abs(xi)/rho", "first break")


def verdict_text(report: Analysis) -> str:
    return "every task satisfied and every bound held" if report.ok else "FAILED"


def end_kind(report: Analysis) -> str:
    """How an incomplete recording ended: damaged, incomplete (no Stop) or truncated."""
    note = report.end_note
    return ("damaged" if "damaged" in note else
            "incomplete" if "Stop is not" in note else "truncated")


def task_rows(report: Analysis) -> list[tuple[str, ...]]:
    """One row per task, the cells of :data:`TASK_HEADER`."""
    rows: list[tuple[str, ...]] = []
    for t in report.tasks:
        least = "not reached" if not t.window_recorded else f"{t.least_robustness:.4f}"
        rows.append((f"phi_{t.agent}", t.formula, f"[{t.window[0]:g}, {t.window[1]:g}]", least,
                     "yes" if t.satisfied else "NO"))
    return rows


def estimate_rows(report: Analysis) -> list[tuple[str, ...]]:
    """One row per estimate a task reads, the cells of :data:`ESTIMATE_HEADER`."""
    return [(f"x^{e.estimator}_{e.target}", f"phi_{','.join(map(str, e.used_by))}",
             f"{e.max_error_over_delta:.4f}", str(e.first_break_s or "-"),
             f"{e.max_xi_over_rho:.4f}", str(e.first_xi_break_s or "-"))
            for e in report.estimates if e.used_by]


def other_estimates(report: Analysis) -> str:
    """One line on the estimates no task reads ("" if there are none)."""
    others = [e for e in report.estimates if not e.used_by]
    if not others:
        return ""
    worst = max(others, key=lambda e: e.max_error_over_delta)
    return (f"The other {len(others)} estimates: largest abs(x~)/delta "
            f"{worst.max_error_over_delta:.4f} (x^{worst.estimator}_{worst.target}).")


def links_summary(report: Analysis) -> str:
    gaps = [link for link in report.links if link.gaps]
    return f"{len(report.links)} directed links; " + (
        f"{len(gaps)} with gaps." if gaps else "no gaps, largest data age 0 ticks.")


def fault_summary(f: FaultAnalysis) -> str:
    """What one fault broke, and whether it recovered, in one line."""
    heal = f"healed at {f.heal_s:g} s" if f.heal_s is not None else "not healed"
    return (f"{f.fault} ({heal}): "
            + (f"{len(f.broken_bounds)} estimation bounds broken; "
               + ("all held again after the heal" if f.recovered else "NOT all recovered")
               if f.broken_bounds else "no bound broken")
            + (f"; tasks broken: {list(f.tasks_broken)}" if f.tasks_broken else
               "; every task still satisfied"))


def bound_summary(b: BrokenBound) -> str:
    """One bound a fault broke, in one line."""
    readers = " (read by phi_" + ",".join(map(str, b.used_by)) + ")" if b.used_by else ""
    return (f"{b.estimate}{readers}: abs(x~)/delta up to {b.max_error_over_delta:.3f} "
            f"between {b.first_s:.2f} s and {b.last_s:.2f} s; "
            f"{'recovered' if b.recovered else 'not recovered'}")


# --- the page ----------------------------------------------------------------------------

STYLE = """
body { font-family: sans-serif; max-width: 60em; margin: 2em auto; padding: 0 1em;
       color: #222; line-height: 1.4; }
table { border-collapse: collapse; margin: 0.5em 0 1em; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.6em; text-align: left; }
td.number { text-align: right; font-variant-numeric: tabular-nums; }
tr.failed td { background: #fdd; }
.verdict { font-weight: bold; }
.verdict.failed, .warning { color: #a00; }
figure { margin: 1.5em 0; }
figure img { max-width: 100%; height: auto; }
figcaption { font-size: 0.9em; color: #444; }
code { font-size: 0.95em; }
"""


def _table(header, rows, row_class=lambda row: "", numbers=()) -> str:
    head = "".join(f"<th>{escape(h)}</th>" for h in header)
    body = []
    for row in rows:
        cls = row_class(row)
        cells = "".join(
            f'<td class="number">{escape(c)}</td>' if n in numbers else f"<td>{escape(c)}</td>"
            for n, c in enumerate(row))
        body.append(f'<tr class="{cls}">{cells}</tr>' if cls else f"<tr>{cells}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _list(items) -> str:
    return "<ul>" + "".join(f"<li>{item}</li>" for item in items) + "</ul>"


def html_report(report: Analysis, agent: int, figures: list[tuple[str, str, str]]) -> str:
    """The page: the analysis and ``figures``, each ``(name, caption, data URI)``.

    Parameters
    ----------
    report : Analysis
    agent : int
        The agent the figures show.
    figures : list of (str, str, str)
        The figure's file name (its alt text), its caption and its ``data:`` URI.
    """
    title = f"Analysis of {Path(report.recording).name}"
    parts = [f"<h1>{escape(title)}</h1>",
             f"<p>Scenario <code>{escape(report.scenario)}</code>, run "
             f"<code>{escape(str(report.run))}</code>: {report.ticks_recorded} ticks recorded, "
             f"up to t = {report.ends_at_s:.3f} s.</p>"]
    if not report.complete:
        parts.append(f'<p class="warning"><strong>The recording is {end_kind(report)}:'
                     f"</strong> {escape(report.end_note)}. Everything below is computed "
                     "from what is there.</p>")
    if report.stop_reason and report.stop_reason != "horizon":
        parts.append(f'<p class="warning"><strong>The run was stopped:</strong> '
                     f"{escape(report.stop_reason)}</p>")
    parts.append(f'<p>Verdict: <span class="verdict{"" if report.ok else " failed"}">'
                 f"{escape(verdict_text(report))}</span></p>")
    if report.notes:
        parts += ["<h2>Notes</h2>", _list(escape(note) for note in report.notes)]
    parts += ["<h2>Tasks (robustness recomputed from the recorded true states)</h2>",
              _table(TASK_HEADER, task_rows(report),
                     row_class=lambda row: "failed" if row[-1] == "NO" else "", numbers=(3,)),
              "<h2>Estimates read by tasks</h2>",
              _table(ESTIMATE_HEADER, estimate_rows(report), numbers=(2, 3, 4, 5))]
    others = other_estimates(report)
    if others:
        parts.append(f"<p>{escape(others)}</p>")
    parts += ["<h2>Links</h2>", f"<p>{escape(links_summary(report))}</p>",
              "<details><summary>every link</summary>",
              _table(("from", "to", "messages", "gaps", "held ticks", "largest data age [ticks]"),
                     [tuple(map(str, (link.sender, link.receiver, link.messages, link.gaps,
                                      link.held_ticks, link.largest_data_age_ticks)))
                      for link in report.links],
                     row_class=lambda row: "failed" if row[3] != "0" else "",
                     numbers=(2, 3, 4, 5)),
              "</details>", "<h2>Decisions</h2>",
              _list([escape(f"{d.decision}: {d.reason}") for d in report.decisions]
                    or ["none"]),
              "<h2>Faults</h2>"]
    faults = []
    for f in report.faults:
        line = escape(fault_summary(f))
        if f.broken_bounds:
            line += _list(escape(bound_summary(b)) for b in f.broken_bounds)
        faults.append(line)
    parts.append(_list(faults or ["none"]))
    parts.append(f"<h2>Figures for agent {agent} (the panels of the paper's Fig. 4)</h2>")
    for name, caption, uri in figures:
        parts.append(f'<figure><img src="{escape(uri)}" alt="{escape(name)}">'
                     f"<figcaption>{escape(caption)}</figcaption></figure>")
    body = "\n".join(parts)
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{escape(title)}</title>\n<style>{STYLE}</style>\n</head>\n"
            f"<body>\n{body}\n</body>\n</html>\n")
