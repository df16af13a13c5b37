"""metrics.json (phases, metrics, bounds, pass/fail) and the offline report.html: the file shape
round-trips and is validated; the page is self-contained (pictures as data: URIs, nothing
fetched); headless Chromium opens it without a console error or a request to anything but the
file itself, and its screenshot is not blank. A page that does fetch something is caught by the
same harness (so the browser test can fail)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest
from browser_support import CHROMIUM, file_url, png_size_and_spread, visit

from companion.cli import main as companion_main
from companion.report.errors import MetricsError, PictureError
from companion.report.html import render_report, write_report
from companion.report.metrics import (
    Bound,
    Image,
    Metric,
    Metrics,
    Phase,
    load_metrics,
    metrics_from_json,
    write_metrics,
)

needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install chromium; "
                             ".ci/run installs it where apt-get is available)")


def plot_png(path: Path, seed: int) -> Path:
    rng = np.random.default_rng(seed)
    fig, ax = plt.subplots(figsize=(5, 3), dpi=80)
    ax.plot(np.cumsum(rng.normal(size=200)), color="tab:blue")
    ax.set_title(f"figure {seed}")
    fig.savefig(path, format="png")
    plt.close(fig)
    return path


def sample(tmp: Path) -> Metrics:
    (tmp / "survey").mkdir(exist_ok=True)
    plot_png(tmp / "survey" / "track.png", 1)
    plot_png(tmp / "field.png", 2)
    return Metrics("Cooperative mission <demo>", (
        Phase("survey", "Terrain-following survey", "The plane's lanes & photos.", (
            Metric("cross_track_rms_m", 0.8, "m", "cross-track error, RMS",
                   Bound("<=", 2.0, "paper, Table 3")),
            Metric("solve_time_p99_ms", 4.1, "ms", "QP solve time, 99th percentile"),
        ), (Image("survey/track.png", "the track over the DEM"),)),
        Phase("field", "In-field work", "", (
            Metric("clearance_min_m", 0.3, "m", "closest approach to a row",
                   Bound(">=", 0.5, "rover half-width margin")),
            Metric("slip_max", math.nan, "", "largest slip ratio", Bound("<=", 0.2)),
        ), (Image("field.png", "both vehicles' tracks"),)),
    ))


def test_pass_and_fail_follow_the_bounds(tmp_path: Path) -> None:
    m = sample(tmp_path)
    survey, field = m.phases
    assert [x.passed for x in survey.metrics] == [True, None]
    assert survey.passed
    assert [x.passed for x in field.metrics] == [False, False]  # NaN: not measured, fails
    assert not field.passed and not m.passed


def test_metrics_json_round_trips_and_states_its_verdicts(tmp_path: Path) -> None:
    path = write_metrics(tmp_path / "metrics.json", sample(tmp_path))
    data = json.loads(path.read_text())
    assert data["schema"] == "companion.metrics/1"
    assert data["pass"] is False
    assert [p["pass"] for p in data["phases"]] == [True, False]
    assert data["phases"][1]["metrics"][1]["value"] is None  # NaN written as null
    back = load_metrics(path)
    assert back.to_json() == data


@pytest.mark.parametrize(("edit", "where"), [
    (lambda d: d["phases"][0]["metrics"][0].__setitem__("pass", False),
     "phases[0].metrics[0]: says pass=false"),
    (lambda d: d["phases"][0].__setitem__("colour", "red"), "phases[0]: unknown key 'colour'"),
    (lambda d: d["phases"][0]["metrics"][0]["bound"].__setitem__("op", "~"),
     "phases[0].metrics[0].bound: bound op '~'"),
    (lambda d: d["phases"][1]["metrics"][0].__setitem__("value", "0.3"),
     "phases[1].metrics[0].value: expected a number"),
    (lambda d: d.__setitem__("pass", True), "says pass=true but its phases give false"),
    (lambda d: d.__setitem__("schema", "x/2"), "schema 'x/2'"),
])
def test_a_bad_metrics_file_is_one_error_naming_the_place(
        tmp_path: Path, edit: object, where: str) -> None:
    data = sample(tmp_path).to_json()
    edit(data)  # type: ignore[operator]
    path = tmp_path / "metrics.json"
    path.write_text(json.dumps(data))
    with pytest.raises(MetricsError) as err:
        load_metrics(path)
    assert str(err.value).startswith(f"{path}: ")
    assert where in str(err.value)
    with pytest.raises(MetricsError):
        metrics_from_json(data)


def test_the_page_holds_everything_and_links_to_nothing(tmp_path: Path) -> None:
    page = render_report(sample(tmp_path), tmp_path)
    # every picture is inside the page, as base64 PNG
    sources = re.findall(r'<img src="([^"]*)"', page)
    assert len(sources) == 2 and all(s.startswith("data:image/png;base64,") for s in sources)
    # no URL to anything: no scheme other than data:, no src/href to a file
    assert not re.search(r"(https?|ftp|wss?)://", page)
    assert not re.search(r"""(src|href)=["'](?!data:|#)""", page)
    assert "<script" not in page and "@import" not in page and "url(" not in page
    assert "default-src 'none'" in page  # the browser refuses any fetch as well
    # text is escaped
    assert "Cooperative mission &lt;demo&gt;" in page and "lanes &amp; photos" in page
    # the 2 failing metrics, their phase (contents and heading), the run
    assert page.count('class="verdict fail"') == 5
    assert "not measured" in page


def test_a_missing_or_non_png_picture_is_an_error(tmp_path: Path) -> None:
    m = sample(tmp_path)
    (tmp_path / "field.png").write_text("not a png")
    with pytest.raises(PictureError, match=r"field\.png: not a PNG file"):
        render_report(m, tmp_path)
    (tmp_path / "field.png").unlink()
    with pytest.raises(PictureError, match=r"field\.png: cannot read"):
        render_report(m, tmp_path)


def test_cli_writes_the_report_and_rejects_bad_input(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    metrics = write_metrics(tmp_path / "metrics.json", sample(tmp_path))
    assert companion_main(["report", str(metrics)]) == 0
    assert (tmp_path / "report.html").read_text().startswith("<!DOCTYPE html>")
    metrics.write_text("{")
    assert companion_main(["report", str(metrics), "--out", str(tmp_path / "r2.html")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{metrics}:1: not JSON" in err
    assert not (tmp_path / "r2.html").exists()


@needs_chromium
def test_chromium_opens_the_report_offline_without_errors(tmp_path: Path) -> None:
    out = write_report(write_metrics(tmp_path / "metrics.json", sample(tmp_path)))
    page = visit(file_url(out))
    assert page.loaded
    assert page.console_errors == []
    schemes = {url.split(":", 1)[0] for url in page.requests}
    assert page.requests and schemes <= {"file", "data"}, page.requests
    width, height, spread = png_size_and_spread(page.screenshot_png)
    assert (width, height) == (1200, 1600)
    assert spread > 0.05  # text, tables and plots: not a blank page
    (tmp_path / "screenshot.png").write_bytes(page.screenshot_png)


@needs_chromium
def test_the_browser_harness_sees_a_fetch_and_a_console_error(tmp_path: Path) -> None:
    # a page that does what the report must not: fetch from the network, fail a script
    bad = tmp_path / "bad.html"
    bad.write_text('<!DOCTYPE html><html><body><img src="http://127.0.0.1:9/x.png">'
                   "<script>console.error('boom'); undefined_function();</script>"
                   "</body></html>")
    page = visit(file_url(bad))
    assert "http://127.0.0.1:9/x.png" in page.requests
    assert any("boom" in e for e in page.console_errors)
    assert any("undefined_function" in e or "Uncaught" in e for e in page.console_errors)
    # and a blank page is seen as blank
    blank = tmp_path / "blank.html"
    blank.write_text("<!DOCTYPE html><html><body></body></html>")
    assert png_size_and_spread(visit(file_url(blank)).screenshot_png)[2] < 1e-3
