"""`bayesbrt report --html`: the browsable report of a replay of the embedded sample
(ingested with its maps, replayed on the tiny bank): its files, links and sizes, and, in a
real headless browser (Debian's Chromium driven by Playwright), the index, its sortable
table, a row opening its interaction, and the step slider."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import re
import shutil
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest
from typer.testing import CliRunner

from bayesbrt_cli.cli import app
from bayesbrt_cli.config import load_config
from bayesbrt_cli.stages.ingest import ingest
from bayesbrt_cli.stages.replay import replay
from bayesbrt_cli.stages.report import report

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"
pytestmark = pytest.mark.slow  # an ingest and a replay of the sample first (about a minute)
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


@pytest.fixture(scope="module")
def cfg():
    base = load_config(REPO / "configs" / "tiny.toml")
    human = dataclasses.replace(
        base.human,
        n_accel_profiles=8,
        n_yaw_rate_profiles=7,
        n_robot_accel_profiles=5,
        n_robot_steer_profiles=3,
    )
    rep = dataclasses.replace(
        base.report, slice_interactions=1, slice_times=2, bootstrap_samples=200
    )
    return dataclasses.replace(base, human=human, report=rep)


@pytest.fixture(scope="module")
def replay_dir(cfg, tiny_bank_dir, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("html")
    ingest([SAMPLE / "recorded_trackfiles"], root / "ingest", cfg, SAMPLE / "maps", progress=False)
    replay(root / "ingest", tiny_bank_dir, root / "replay", cfg, limit=1, progress=False)
    return root / "replay"


@pytest.fixture(scope="module")
def reported(replay_dir, tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("report")
    return report(replay_dir, out, progress=False, html=True), out


def _links(text: str) -> list[str]:
    """The relative links of a page (a ``data:`` URI is no file)."""
    return [u for u in re.findall(r'(?:href|src)="([^"#]+)"', text) if not u.startswith("data:")]


def _page_data(path: Path, element: str) -> dict:
    found = re.search(
        rf'<script type="application/json" id="{element}">(.*?)</script>', path.read_text()
    )
    assert found, path
    return json.loads(found.group(1))


def test_the_folder_holds_an_index_a_page_per_interaction_and_its_assets(reported) -> None:
    info, out = reported
    html = out / "html"
    assert info.html == html / "index.html" and (html / "index.html").is_file()
    assert (html / "assets" / "report.js").is_file() and (html / "assets" / "report.css").is_file()
    rows = _page_data(html / "index.html", "report-data")["rows"]
    pages = sorted((html / "interactions").glob("*.html"))
    assert len(rows) == len(pages) >= 2
    assert {r["page"] for r in rows} == {p.stem for p in pages}
    assert list((html / "maps").glob("*.js")), "the sample's lanelet maps"
    assert any(p.name == "evaluation.png" for p in (html / "figures").iterdir())
    page = _page_data(pages[0], "page-data")
    assert page["frames"] is not None and page["slices"] is not None
    assert set(page["slices"]["planes"]) <= {"full", "bayes", "least_conservative"}
    assert len(page["steps"]) == len(page["t"]) == len(page["rel"]["px"])
    # sizes: a page is a few tens of kilobytes on this grid
    assert max(p.stat().st_size for p in pages) < 400_000


def test_every_link_of_the_index_and_the_pages_resolves(reported) -> None:
    _, out = reported
    html = out / "html"
    index = html / "index.html"
    targets = [html / unquote(link) for link in _links(index.read_text())]
    targets += [
        html / "interactions" / f"{r['page']}.html"
        for r in _page_data(index, "report-data")["rows"]
    ]
    for page in (html / "interactions").glob("*.html"):
        targets += [page.parent / unquote(link) for link in _links(page.read_text())]
    assert targets
    missing = [str(t) for t in targets if not t.resolve().is_file()]
    assert not missing, missing
    assert not any(link.startswith(("http:", "https:", "//")) for link in _links(index.read_text()))


def test_a_report_without_html_keeps_its_outputs_and_drops_the_old_link(
    replay_dir, tmp_path
) -> None:
    with_html = report(replay_dir, tmp_path / "a", progress=False, html=True)
    plain = report(replay_dir, tmp_path / "b", progress=False)
    assert plain.html is None and not (tmp_path / "b" / "html").exists()
    for name in ("summary.md", "summary.parquet"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert with_html.html.is_file()
    report(replay_dir, tmp_path / "a", progress=False)  # again without: no dangling link
    assert not (tmp_path / "a" / "html").is_symlink()


def test_the_cli_writes_it(replay_dir, tmp_path) -> None:
    result = CliRunner().invoke(
        app, ["report", str(replay_dir), "--out", str(tmp_path), "--html", "--quiet"]
    )
    assert result.exit_code == 0, result.output
    assert "index.html" in result.output and (tmp_path / "html" / "index.html").is_file()


@contextlib.contextmanager
def _browser_page():
    """(a page of Playwright's Chromium on the system browser, the console errors and page
    errors it collects), the browser closed afterwards; or skip with the reason."""
    if not Path(CHROMIUM).exists() and shutil.which("chromium") is None:
        pytest.skip("Chromium is not installed (apt-get install chromium); .ci/run installs it")
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="playwright is not installed (pip install -e '.[dev]')"
    )
    executable = CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            errors: list[str] = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            yield page, errors
        finally:
            browser.close()


def _assert_screenshot(page, path: Path) -> None:
    """A full-page screenshot into ``path``: a PNG of some substance."""
    page.screenshot(path=str(path), full_page=True)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_the_report_works_in_a_headless_browser(reported, tmp_path) -> None:
    _, out = reported
    index = (out / "html" / "index.html").resolve()
    with _browser_page() as (page, errors):
        page.goto(index.as_uri())
        rows = page.locator("#interaction-table tbody tr")
        assert rows.count() >= 2
        assert not errors, errors

        # sort by the interaction column, both ways
        header = page.locator("#interaction-table thead th", has_text="interaction")
        header.click()
        first = rows.nth(0).locator("td").nth(1).inner_text()
        header.click()
        assert rows.nth(0).locator("td").nth(1).inner_text() != first
        assert "sorted-desc" in (header.get_attribute("class") or "")
        # the filter narrows the table (the cell shows the id less its scenario's prefix)
        page.fill("#filter", rows.nth(0).locator("td").nth(1).get_attribute("title"))
        assert rows.count() == 1
        page.fill("#filter", "")

        # a row opens its interaction
        href = rows.nth(0).get_attribute("data-href")
        rows.nth(0).locator("td").nth(0).click()
        page.wait_for_load_state("load")
        assert unquote(urlparse(page.url).path).endswith(href)
        assert page.locator("h1").inner_text().strip()
        assert not errors, errors

        # the slider moves the step: the label and the marker follow
        slider = page.locator("#step-slider")
        label = page.locator("#step-label")
        before = (label.inner_text(), page.get_attribute("#belief", "data-marker"))
        n = int(slider.get_attribute("max"))
        assert n >= 1
        target = 0 if int(slider.input_value()) > 0 else n
        slider.evaluate(
            "(el, v) => { el.value = v; el.dispatchEvent(new Event('input')); }", target
        )
        after = (label.inner_text(), page.get_attribute("#belief", "data-marker"))
        assert after[0] != before[0] and after[1] != before[1]
        assert page.get_attribute("#slice", "data-marker")
        page.click("#play")
        page.wait_for_timeout(350)
        page.click("#play")
        assert not errors, errors

        _assert_screenshot(page, tmp_path / "interaction.png")


@pytest.fixture(scope="module")
def dev_reported(cfg, tiny_bank_dir, dev_ingest_dir, tmp_path_factory) -> Path:
    """The HTML report of the development set (eight locations, ingested once per run)
    replayed on the tiny bank, two interactions per location."""
    root = tmp_path_factory.mktemp("html_dev")
    replay(dev_ingest_dir, tiny_bank_dir, root / "replay", cfg, limit=2, progress=False)
    report(root / "replay", root / "report", progress=False, html=True)
    return root / "report" / "html"


def test_the_dev_set_report_lists_all_eight_locations_and_clicks_through(
    dev_reported, tmp_path
) -> None:
    html = dev_reported
    rows_data = _page_data(html / "index.html", "report-data")["rows"]
    scenarios = sorted({r["scenario"] for r in rows_data})
    assert len(scenarios) == 8 and len(rows_data) == 16
    # every location's lanelet map was read from the paths the ingest recorded
    assert sorted(p.stem for p in (html / "maps").glob("*.js")) == scenarios
    with _browser_page() as (page, errors):
        page.goto((html / "index.html").resolve().as_uri())
        rows = page.locator("#interaction-table tbody tr")
        assert rows.count() == len(rows_data)
        shown = {rows.nth(i).locator("td").nth(0).inner_text() for i in range(rows.count())}
        assert sorted(shown) == scenarios
        assert not errors, errors

        # the last location alone, then its first row opens its page
        page.select_option("#scenario", scenarios[-1])
        assert rows.count() == 2
        href = rows.nth(0).get_attribute("data-href")
        rows.nth(0).locator("td").nth(2).click()
        page.wait_for_load_state("load")
        assert unquote(urlparse(page.url).path).endswith(href)
        assert scenarios[-1] in page.locator("h1").inner_text()
        assert page.get_attribute("#map", "data-outlines") not in (None, "0")
        assert not errors, errors

        # the slider moves the step
        label = page.locator("#step-label")
        before = label.inner_text()
        n = int(page.locator("#step-slider").get_attribute("max"))
        assert n >= 1
        page.locator("#step-slider").evaluate(
            "(el, v) => { el.value = v; el.dispatchEvent(new Event('input')); }", n
        )
        assert label.inner_text() != before
        assert not errors, errors

        _assert_screenshot(page, tmp_path / "dev_interaction.png")


def test_on_the_synthetic_sample_the_findings_say_they_are_no_evidence(reported) -> None:
    from bayesbrt_cli.report.markdown import SYNTHETIC_SAMPLE_NOTE

    _, out = reported
    assert "four findings" in (out / "summary.md").read_text()
    assert SYNTHETIC_SAMPLE_NOTE in (out / "summary.md").read_text()
    assert SYNTHETIC_SAMPLE_NOTE in (out / "html" / "index.html").read_text()
