"""The browsable HTML report: the writer. It receives what to show, already computed
(:mod:`bayesbrt_cli.report.html_data` gathers it), and writes static files only::

    html/index.html                 the findings, the summary table, the figures, a sortable
                                    and filterable table of every replayed interaction
    html/interactions/<name>.html   one page per interaction: map and tracks, BRT slices,
                                    belief, boxes against the driver's controls, a step slider
    html/maps/<scenario>.js         a scenario's lanelet outlines, shared by its pages
    html/assets/report.js, .css     the one script and style sheet every page loads
    html/figures/*.png              the report's figures (hard links where possible)

No server and no network at view time: each page holds its data as JSON in a
``<script type="application/json">`` element; a map is a small script (a ``file://`` page
may load a script but not fetch a file). Numerics-free: formatting and templating only.
"""

from __future__ import annotations

import html
import json
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from bayesbrt_cli.figure_style import legend_label, monitor_style

__all__ = [
    "ASSET_NAMES",
    "HTML_FOLDER",
    "InteractionPage",
    "OWNED_NAMES",
    "ReportOverview",
    "css_colour",
    "interaction_title",
    "monitor_legend",
    "owns",
    "page_name",
    "write_html_report",
]

HTML_FOLDER = "html"  # the report's subfolder
ASSETS = Path(__file__).with_name("html_assets")
ASSET_NAMES = ("report.js", "report.css")

# matplotlib's tab10 names (figure_style's colours) as CSS colours
_TAB10 = {
    "tab:blue": "#1f77b4",
    "tab:orange": "#ff7f0e",
    "tab:green": "#2ca02c",
    "tab:red": "#d62728",
    "tab:purple": "#9467bd",
    "tab:brown": "#8c564b",
    "tab:pink": "#e377c2",
    "tab:gray": "#7f7f7f",
    "tab:olive": "#bcbd22",
    "tab:cyan": "#17becf",
}


def css_colour(colour: str) -> str:
    """A matplotlib colour of :mod:`bayesbrt_cli.figure_style` as CSS: a tab10 name as its
    hex code, a grey level ("0.4") as ``rgb()``, anything else (a CSS name, a hex) as it is."""
    if colour in _TAB10:
        return _TAB10[colour]
    try:
        grey = float(colour)
    except ValueError:
        return colour
    level = round(255 * min(max(grey, 0.0), 1.0))
    return f"rgb({level},{level},{level})"


def monitor_legend(monitors: Iterable[str]) -> list[dict]:
    """[{name, label, legend, colour (CSS)}] of ``monitors``, in the order given: each
    monitor's label and colour from :func:`bayesbrt_cli.figure_style.monitor_style`, and
    its legend entry (:func:`~bayesbrt_cli.figure_style.legend_label`: the oracle's says
    that it is one)."""
    out = []
    for name in monitors:
        colour, label = monitor_style(name)
        out.append(
            {
                "name": name,
                "label": label,
                "legend": legend_label(name),
                "colour": css_colour(colour),
            }
        )
    return out


def page_name(scenario: str, interaction_id: str) -> str:
    """The file stem of an interaction's page: ``<scenario>__<id>``, characters other than
    letters, digits, ``.``, ``_`` and ``-`` as ``_`` (unique per interaction)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", f"{scenario}__{interaction_id}").strip("_.")


def interaction_title(scenario: str, interaction_id: str) -> str:
    """An interaction's heading, ``<scenario> / <id>``, the id less a leading
    ``<scenario>/`` (ingest's ids begin with their recording's scenario)."""
    prefix = f"{scenario}/"
    short = interaction_id[len(prefix) :] if interaction_id.startswith(prefix) else interaction_id
    return f"{scenario} / {short}"


@dataclass(frozen=True)
class InteractionPage:
    """One interaction's page. ``payload``: the JSON-ready data its script draws (see
    :func:`bayesbrt_cli.report.html_data.interaction_payload`); ``map_scenario``: the
    scenario whose ``maps/<scenario>.js`` the page loads, None without a map."""

    name: str
    title: str
    payload: dict
    map_scenario: str | None = None


@dataclass(frozen=True)
class ReportOverview:
    """What ``index.html`` shows. Tables are (header cells, rows of text cells);
    ``interactions``: one JSON-ready row per interaction (keys ``page``, ``scenario``,
    ``interaction_id``, ``duration_s`` and per monitor ``area/<m>``, ``oc/<m>``,
    ``breach/<m>``, ``miss/<m>``); ``figures``: the report's PNGs, shown in this order."""

    title: str
    lines: tuple[str, ...]
    summary: tuple[tuple[str, ...], tuple[tuple[str, ...], ...]]
    findings: tuple[tuple[str, ...], tuple[tuple[str, ...], ...]] | None
    findings_note: str
    monitors: tuple[str, ...]
    interactions: tuple[dict, ...]
    figures: tuple[Path, ...] = ()
    notes: tuple[str, ...] = field(default_factory=tuple)


def _json_script(element_id: str, data) -> str:
    """``data`` as JSON inside a script element that no text of it can close."""
    text = json.dumps(data, separators=(",", ":"), allow_nan=False)
    text = text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
    return f'<script type="application/json" id="{element_id}">{text}</script>'


def _table(head: tuple[str, ...], rows: Iterable[tuple[str, ...]], css: str = "") -> str:
    cells = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "\n".join(
        "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in rows
    )
    return f'<table class="{css}"><thead><tr>{cells}</tr></thead><tbody>\n{body}\n</tbody></table>'


_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<link rel="icon" href="data:,">
<link rel="stylesheet" href="{root}assets/report.css">
</head>
<body class="{kind}">
{body}
{scripts}
<script src="{root}assets/report.js"></script>
</body>
</html>
"""


def _page(title: str, kind: str, root: str, body: str, scripts: str = "") -> str:
    return _PAGE.format(title=html.escape(title), kind=kind, root=root, body=body, scripts=scripts)


_SUMMARY_FIGURES = ("evaluation", "entries")


def _figures(names: list[str]) -> str:
    return "".join(
        f'<figure><a href="figures/{html.escape(n)}"><img src="figures/{html.escape(n)}" '
        f'alt="{html.escape(n)}" loading="lazy"></a><figcaption>{html.escape(n)}</figcaption>'
        "</figure>"
        for n in names
    )


def _index_html(overview: ReportOverview, figure_names: list[str]) -> str:
    lines = "".join(f"<p>{html.escape(line)}</p>" for line in overview.lines)
    notes = "".join(f'<p class="note">{html.escape(n)}</p>' for n in overview.notes)
    parts = [
        f"<header><h1>{html.escape(overview.title)}</h1>{lines}{notes}</header>",
        "<main>",
        '<section id="summary"><h2>Summary per scenario and monitor</h2>',
        _table(*overview.summary, css="summary"),
        "</section>",
    ]
    if overview.findings is not None:
        parts += [
            '<section id="findings"><h2>The paper\'s four findings for the Bayesian monitor</h2>',
            _table(*overview.findings, css="findings"),
            f'<p class="note">{html.escape(overview.findings_note)}</p>',
            "</section>",
        ]
    parts += [
        '<section id="interactions"><h2>Interactions</h2>',
        '<div class="controls"><label>filter <input id="filter" type="search" '
        'placeholder="id or scenario"></label> <label>scenario <select id="scenario">'
        '<option value="">all</option></select></label> <label><input id="violated-only" '
        'type="checkbox"> violated by some monitor</label> <span id="count"></span></div>',
        '<p class="note">Click a column to sort, a row to open its interaction. Area: mean '
        "BRT slice area (m^2); OC: mean over-conservatism against the least-conservative "
        "oracle (%); breach: the step the state entered the monitor's BRT; miss: box-miss "
        "steps (%).</p>",
        '<div class="scroll"><table id="interaction-table" class="interactions"></table></div>',
        "</section>",
    ]
    # the summary figures first; the drawn interactions' figures folded away below
    shared = [n for n in figure_names if n.startswith(_SUMMARY_FIGURES)]
    drawn = [n for n in figure_names if n not in shared]
    if shared:
        at = parts.index('<section id="interactions"><h2>Interactions</h2>')
        parts[at:at] = [
            '<section id="figures"><h2>Figures</h2><div class="figures">',
            _figures(shared),
            "</div></section>",
        ]
    if drawn:
        parts += [
            '<section id="drawn"><details><summary>Figures of the drawn interactions '
            f'({len(drawn)})</summary><div class="figures">',
            _figures(drawn),
            "</div></details></section>",
        ]
    parts.append("</main>")
    data = {"monitors": monitor_legend(overview.monitors), "rows": list(overview.interactions)}
    return _page(overview.title, "index", "", "\n".join(parts), _json_script("report-data", data))


def _interaction_html(page: InteractionPage) -> str:
    body = f"""<header><a href="../index.html">&larr; all interactions</a>
<h1>{html.escape(page.title)}</h1><div id="facts"></div></header>
<div id="player"><button id="play" type="button">play</button>
<input id="step-slider" type="range" min="0" max="0" value="0" step="1">
<span id="step-label"></span></div>
<main class="panels">
<section><h2>Map and tracks</h2><canvas id="map" width="560" height="420"></canvas></section>
<section><h2>BRT slice (px, py), robot frame</h2><canvas id="slice" width="560" height="420">
</canvas><p id="slice-label" class="note"></p></section>
<section><h2>Belief over roles x betas</h2><canvas id="belief" width="560" height="300"></canvas>
</section>
<section><h2>Human acceleration box vs the driver's</h2>
<canvas id="accel" width="560" height="260"></canvas></section>
<section><h2>Human yaw-rate box vs the driver's</h2>
<canvas id="yaw" width="560" height="260"></canvas></section>
<section><h2>Legend</h2><div id="legend"></div></section>
</main>"""
    data = dict(page.payload, legend=monitor_legend(page.payload["monitors"]))
    scripts = _json_script("page-data", data)
    if page.map_scenario is not None:
        scripts += f'\n<script src="../maps/{html.escape(_map_file(page.map_scenario))}"></script>'
    return _page(page.title, "interaction", "../", body, scripts)


def _map_file(scenario: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", scenario) + ".js"


def _map_script(scenario: str, outlines: list[list[float]]) -> str:
    data = json.dumps({"scenario": scenario, "outlines": outlines}, separators=(",", ":"))
    return f"window.BAYESBRT_MAPS=window.BAYESBRT_MAPS||{{}};window.BAYESBRT_MAPS[{json.dumps(scenario)}]={data};\n"


def _write_text(path: Path, text: str) -> int:
    data = text.encode("utf-8")
    path.write_bytes(data)
    return len(data)


def write_html_report(
    folder: Path,
    overview: ReportOverview,
    pages: Iterable[InteractionPage],
    maps: dict[str, list[list[float]]],
    link_file,
    n_pages: int | None = None,
    progress: bool = True,
) -> dict:
    """Write the HTML report into the new folder ``folder`` (which must not exist; the
    caller stages it and renames it into place). ``pages`` may be a generator: each page
    is written and dropped. ``maps``: scenario -> lanelet outlines (flat [x0, y0, x1, ...]
    in m); ``link_file(source, target)`` puts a figure in place (a hard link or a copy).

    Returns {"index": path, "n_pages": int, "bytes": int}."""
    from tqdm.auto import tqdm

    folder = Path(folder)
    folder.mkdir()
    for sub in ("assets", "interactions", "maps", "figures"):
        (folder / sub).mkdir()
    written = 0
    for name in ASSET_NAMES:
        written += _write_text(folder / "assets" / name, (ASSETS / name).read_text("utf-8"))
    names = []
    for path in overview.figures:
        if path.name not in names:
            link_file(path, folder / "figures" / path.name)
            names.append(path.name)
    for scenario, outlines in maps.items():
        written += _write_text(
            folder / "maps" / _map_file(scenario), _map_script(scenario, outlines)
        )
    count = 0
    for page in tqdm(pages, total=n_pages, desc="report: html", unit="page", disable=not progress):
        written += _write_text(
            folder / "interactions" / f"{page.name}.html", _interaction_html(page)
        )
        count += 1
    index = folder / "index.html"
    written += _write_text(index, _index_html(overview, names))
    return {"index": index, "n_pages": count, "bytes": written}


# the entry names a published HTML report holds (a report generation's owned names)
OWNED_NAMES = (HTML_FOLDER, "index.html", "assets", "interactions", "maps", *ASSET_NAMES)


def owns(name: str) -> bool:
    """Whether an entry of a published HTML report is the writer's own."""
    return name in OWNED_NAMES or name.endswith((".html", ".js"))
