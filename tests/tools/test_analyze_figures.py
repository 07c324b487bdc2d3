"""The figures of ``swarm analyze`` and its report.html, on a recorded ring-4 run.

Each format writes a file of its type, the file names carry the agent, the page holds
the analysis and its figures and fetches nothing, and no two labels of a panel overlap
(the boxes matplotlib renders them in are compared).
"""

from __future__ import annotations

import base64
import json
import xml.etree.ElementTree as ElementTree
from dataclasses import replace
from html.parser import HTMLParser
from pathlib import Path

import pytest

from swarm_runtime import cli
from swarm_runtime.runtime import design_file
from swarm_runtime.tools.analysis import figures
from swarm_runtime.tools.analysis.replay import analyze, build_trace, load_scenario
from swarm_runtime.tools.recording import read_recording
from swarm_runtime.tools.analysis.page import html_report

pytest.importorskip("matplotlib")
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.transforms import Bbox  # noqa: E402

RING4 = Path(__file__).resolve().parents[1] / "data" / "ring4.toml"
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def ring4(golden):
    """A recorded run of ring-4, the committed golden one: its recording's path."""
    return golden.path


@pytest.fixture(scope="module")
def traced(ring4):
    """(trace, design, scenario) of the recording, as analyze builds them."""
    rec = read_recording(ring4)
    s = load_scenario(rec)
    return build_trace(rec, s), design_file.design_for(s, None), s


def png_width(data: bytes) -> int:
    assert data.startswith(PNG) and data[12:16] == b"IHDR"
    return int.from_bytes(data[16:20], "big")


def test_each_format_writes_a_file_of_its_type(ring4, tmp_path):
    report = analyze(ring4, out=tmp_path, agent=1, formats=["png,svg", "pdf", "svg"], dpi=80)
    by_format: dict[str, list[str]] = {}
    for name in report.figures:
        by_format.setdefault(name.rsplit(".", 1)[1], []).append(name)
    assert sorted(by_format) == ["pdf", "png", "svg"]
    assert all(len(names) == 5 for names in by_format.values())  # svg asked twice: once
    for name in by_format["png"]:
        # --dpi sets the pixels: every panel is figures.WIDTH inches wide.
        assert png_width((tmp_path / name).read_bytes()) == round(figures.WIDTH * 80)
    for name in by_format["svg"]:
        root = ElementTree.parse(tmp_path / name).getroot()
        assert root.tag == "{http://www.w3.org/2000/svg}svg"
    for name in by_format["pdf"]:
        data = (tmp_path / name).read_bytes()
        assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF")
    written = json.loads((tmp_path / "analysis.json").read_text())
    assert written["figures"] == list(report.figures)


def test_the_default_is_png_at_a_print_resolution(ring4, tmp_path):
    report = analyze(ring4, out=tmp_path, agent=2)
    assert len(report.figures) == 5 and all(n.endswith(".png") for n in report.figures)
    assert png_width((tmp_path / report.figures[0]).read_bytes()) == \
        round(figures.WIDTH * figures.DEFAULT_DPI)
    text = (tmp_path / "report.md").read_text()
    assert all(f"![{name}]({name})" in text for name in report.figures)


def test_a_panel_written_twice_is_the_same_bytes(traced, tmp_path):
    trace, d, _ = traced
    panels = figures.draw_panels(trace, d, 2)[:2]
    try:
        for out in ("one", "two"):
            (tmp_path / out).mkdir()
            for panel in panels:
                figures.save(panel, tmp_path / out, figures.FORMATS, dpi=60)
    finally:
        figures.close(panels)
    names = sorted(p.name for p in (tmp_path / "one").iterdir())
    assert len(names) == 6
    for name in names:
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()


def test_two_agents_write_into_one_directory_side_by_side(ring4, tmp_path):
    first = analyze(ring4, out=tmp_path, agent=1, formats=["svg"])
    second = analyze(ring4, out=tmp_path, agent=3, formats=["svg"])
    assert all(n.startswith("agent1_") for n in first.figures)
    assert all(n.startswith("agent3_") for n in second.figures)
    assert not set(first.figures) & set(second.figures)
    on_disk = {p.name for p in tmp_path.glob("*.svg")}
    assert on_disk == set(first.figures) | set(second.figures)
    assert {n.split("_", 1)[1] for n in first.figures} == \
        {n.split("_", 1)[1] for n in second.figures}  # the same five panels


class _Page(HTMLParser):
    """What a browser would fetch (every src and href), the tags, and the table rows."""

    def __init__(self):
        super().__init__()
        self.references: list[str] = []
        self.tags: list[str] = []
        self.images: list[str] = []
        self.rows: list[list[str]] = []
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        for name, value in attrs:
            if name in ("src", "href", "srcset", "poster", "data", "action"):
                self.references.append(value or "")
        if tag == "img":
            self.images.append(dict(attrs)["src"])
        if tag == "tr":
            self.rows.append([])
        if tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.rows[-1].append("".join(self._cell))
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def test_report_html_holds_the_verdict_and_the_figures_and_fetches_nothing(ring4, tmp_path,
                                                                            capsys):
    code = cli.main(["analyze", str(ring4), "--json"])
    tasks = json.loads(capsys.readouterr().out)["tasks"]
    assert code == 0 and tasks
    report = analyze(ring4, out=tmp_path, agent=2, dpi=60)
    text = (tmp_path / "report.html").read_text(encoding="utf-8")
    page = _Page()
    page.feed(text)
    assert page.references and all(ref.startswith("data:") for ref in page.references)
    assert not {"script", "link", "iframe", "object", "embed"} & set(page.tags)
    assert "http://" not in text and "https://" not in text and "url(" not in text
    # The figures are the panels written, as PNG data (svg is not among the formats).
    assert len(page.images) == len(report.figures) == 5
    for uri in page.images:
        head, data = uri.split(",", 1)
        assert head == "data:image/png;base64" and base64.b64decode(data).startswith(PNG)
    # One row per task, as --json reports it.
    rows = {row[0]: row for row in page.rows if row and row[0].startswith("phi_")}
    assert len(rows) == len(tasks)
    for t in tasks:
        row = rows[f"phi_{t['agent']}"]
        assert row[1] == t["formula"]
        assert row[2] == f"[{t['window'][0]:g}, {t['window'][1]:g}]"
        assert float(row[3]) == pytest.approx(t["least_robustness"], abs=5e-5)
        assert row[4] == ("yes" if t["satisfied"] else "NO")
    assert 'Verdict: <span class="verdict">every task satisfied' in text


def test_report_html_embeds_svg_when_svg_is_asked(ring4, tmp_path):
    analyze(ring4, out=tmp_path, agent=4, formats=["pdf,svg"])
    page = _Page()
    page.feed((tmp_path / "report.html").read_text(encoding="utf-8"))
    assert len(page.images) == 5
    for uri in page.images:
        head, data = uri.split(",", 1)
        assert head == "data:image/svg+xml;base64"
        assert ElementTree.fromstring(base64.b64decode(data)).tag.endswith("svg")


def test_every_text_from_the_recording_is_escaped_on_the_page(ring4):
    report = analyze(ring4)
    hostile = '<script>alert("x")</script> & <img src=http://example.org/a.png>'
    page_text = html_report(replace(report, scenario=hostile, notes=(hostile,)), 2, [])
    page = _Page()
    page.feed(page_text)
    assert "script" not in page.tags and "img" not in page.tags and not page.references
    assert page_text.count("&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp;") == 2


# --- labels that do not overlap ----------------------------------------------------------

def label_boxes(fig) -> list[tuple[str, Bbox]]:
    """(what, window box) of every visible text of a drawn figure: the tick labels, the
    axes' titles and labels, their texts and annotations, and each legend as one box."""
    from matplotlib.text import Text
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = []
    for n, ax in enumerate(fig.axes):
        # The axis keeps labels for ticks beyond its limits too; it draws those inside.
        (x0, x1), (y0, y1) = sorted(ax.get_xlim()), sorted(ax.get_ylim())
        texts = [("x tick", t) for t in ax.get_xticklabels()
                 if x0 - 1e-9 * (x1 - x0) <= t.get_position()[0] <= x1 + 1e-9 * (x1 - x0)]
        texts += [("y tick", t) for t in ax.get_yticklabels()
                  if y0 - 1e-9 * (y1 - y0) <= t.get_position()[1] <= y1 + 1e-9 * (y1 - y0)]
        texts += [("title", ax.title), ("x label", ax.xaxis.label), ("y label", ax.yaxis.label),
                  ("offset", ax.xaxis.get_offset_text()), ("offset", ax.yaxis.get_offset_text())]
        texts += [("text", t) for t in ax.texts]
        for what, t in texts:
            if t.get_visible() and t.get_text():  # an annotation's text, not its line
                boxes.append((f"axes {n} {what} {t.get_text()!r}",
                              Text.get_window_extent(t, renderer)))
    for legend in fig.legends + [ax.get_legend() for ax in fig.axes if ax.get_legend()]:
        boxes.append(("legend", legend.get_window_extent(renderer)))
    return boxes


def overlapping_labels(fig) -> list[tuple[str, str]]:
    """The pairs of labels whose boxes intersect (by more than half a pixel), and the
    labels that stick out of the figure, as (label, "outside")."""
    boxes = label_boxes(fig)
    frame = fig.bbox
    found = [(what, "outside") for what, b in boxes
             if b.x0 < frame.x0 - 0.5 or b.y0 < frame.y0 - 0.5 or b.x1 > frame.x1 + 0.5
             or b.y1 > frame.y1 + 0.5]
    for n, (what, box) in enumerate(boxes):
        inner = box.padded(-0.5)
        for other, other_box in boxes[n + 1:]:
            if inner.overlaps(other_box.padded(-0.5)):
                found.append((what, other))
    return found


def test_the_overlap_check_finds_labels_that_overlap():
    """The check of the panels below can fail: a title wider than its figure, and a text
    laid on the tick labels."""
    fig, ax = plt.subplots(figsize=(3, 2))
    ax.set_title("a title that runs far beyond the narrow figure on either side")
    ax.text(0.0, -0.05, "over the tick labels", transform=ax.transAxes)
    try:
        found = overlapping_labels(fig)
        assert any(b == "outside" for _, b in found)
        assert any("over the tick labels" in a + b and "x tick" in a + b for a, b in found)
    finally:
        plt.close(fig)


@pytest.mark.parametrize("agent", [1, 2, 3, 4])
def test_no_two_labels_of_a_panel_overlap(traced, agent):
    trace, d, _ = traced
    panels = figures.draw_panels(trace, d, agent)
    try:
        assert [p.stem for p in panels] == [
            f"agent{agent}_fig4a_trajectories", f"agent{agent}_fig4b_disagreement",
            f"agent{agent}_fig4c_error_norm", f"agent{agent}_fig4d_task_funnel",
            f"agent{agent}_fig4e_true_robustness"]
        for panel in panels:
            assert overlapping_labels(panel.figure) == [], panel.stem
            for what, t in ((w, t) for ax in panel.figure.axes
                            for w, t in [("tick", ax.get_xticklabels()[0]), ("label",
                                                                            ax.xaxis.label)]):
                assert t.get_fontsize() >= 8, (panel.stem, what)  # readable when printed
    finally:
        figures.close(panels)


def test_crowded_agents_get_labels_that_do_not_cover_each_other():
    """Sixteen end points within a metre, as in the case study's (a): every label finds a
    place of its own inside the axes."""
    import numpy as np
    rng = np.random.default_rng(4)
    points = {a: rng.uniform(-0.5, 0.5, size=2) for a in range(1, 17)}
    fig, ax = plt.subplots(figsize=(figures.WIDTH, 6.6), layout="constrained")
    try:
        ax.plot(*np.array(list(points.values())).T, "o")
        ax.set_xlim(-8, 8)
        ax.set_ylim(-8, 8)
        labels = figures.place_agent_labels(fig, ax, points)
        assert sorted(int(t.get_text()) for t in labels) == list(range(1, 17))
        assert overlapping_labels(fig) == []
        frame = ax.get_window_extent()
        from matplotlib.text import Text
        for t in labels:
            box = Text.get_window_extent(t)
            assert frame.x0 <= box.x0 and box.x1 <= frame.x1
            others = [ax.transData.transform(p) for a, p in points.items()
                      if a != int(t.get_text())]
            assert not any(box.contains(*p) for p in others), f"{t.get_text()} on a dot"
    finally:
        plt.close(fig)


# --- the options -------------------------------------------------------------------------

@pytest.mark.parametrize("flags, message", [
    (["--format", "tiff"], "--format 'tiff': expected png, svg, pdf (repeated, or a "
                           "comma-separated list)"),
    (["--format", "png,jpg"], "--format 'png,jpg': expected png, svg, pdf (repeated, or a "
                              "comma-separated list)"),
    (["--dpi", "5000"], "--dpi 5000: expected a whole number from 50 to 1200"),
])
def test_a_bad_figure_option_is_one_clear_line(tmp_path, capsys, flags, message):
    """Refused before the recording is read: the recording named does not even exist."""
    code = cli.main(["analyze", str(tmp_path / "none.mcap"), "--out", str(tmp_path / "r"),
                     *flags])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == f"swarm analyze: error: {message}"
    assert not (tmp_path / "r").exists()


def test_figure_options_without_out_say_so(tmp_path, capsys):
    code = cli.main(["analyze", str(tmp_path / "none.mcap"), "--format", "svg"])
    err = capsys.readouterr().err
    assert code == 2 and "written with --out DIR" in err and "Traceback" not in err


def test_the_predicates_read_as_the_paper_writes_them():
    from swarm_runtime.core import stl
    assert figures.predicate_mathtext(stl.parse("|p2 - p5|^2 <= 70.05")) == \
        r"\|\mathbf{p}_{2} - \mathbf{p}_{5}\|^2 \leq 70.05"
    assert figures.predicate_mathtext(stl.parse("|p1 - [0, 2]|^2 <= 7.05")) == \
        r"\|\mathbf{p}_{1} - [0, 2]^\top\|^2 \leq 7.05"
    for text in ("|p1 - p3|^2 >= 1", "|p1 - [-1.175, -1.618]|^2 <= 7.05"):
        # Every label is mathtext that matplotlib lays out.
        from matplotlib.mathtext import MathTextParser
        MathTextParser("path").parse(f"${figures.predicate_mathtext(stl.parse(text))}$")
    assert figures.predicate_mathtext(stl.parse("x1[0] - 2*x2[1] >= 0.5")) == \
        r"x_{1,1} - 2\,x_{2,2} \geq 0.5"
    assert figures.predicate_mathtext(stl.parse("!(x3[1] >= 0)")) == r"\neg(x_{3,2} \geq 0)"
