"""report.html: valid HTML, self-contained (every figure a data: URI, no script, no network), and read by a
real headless browser (Chromium) with no broken image."""
from __future__ import annotations

import base64
import json
import os
import re
import shutil
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import pytest
from click.testing import CliRunner
from test_plots import hand_built_execution

from tubeplan import plots
from tubeplan.cli import cli
from tubeplan.execute import _segment_dict
from tubeplan.htmlreport import figure_images, render_html, write_html

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
ARTIFACTS = Path(os.environ.get("TUBEPLAN_TEST_ARTIFACTS", Path(__file__).parent / "artifacts"))
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}


class _Tags(HTMLParser):
    """Every start tag with its attributes, and whether the non-void tags are balanced."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack, self.tags, self.errors = [], [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes <{self.stack[-1] if self.stack else None}>")
        else:
            self.stack.pop()


def check_page(text: str, figures: int) -> list:
    """Assert ``text`` is a valid, self-contained page with ``figures`` embedded images; return its tags."""
    html5lib = pytest.importorskip("html5lib", reason="html5lib (test extra) validates the page")
    html5lib.HTMLParser(strict=True).parse(text)  # raises on any parse error
    parser = _Tags()
    parser.feed(text)
    parser.close()
    assert not parser.errors and not parser.stack, (parser.errors, parser.stack)
    tags = parser.tags
    images = [a for t, a in tags if t == "img"]
    assert len(images) == figures
    for a in images:
        m = re.fullmatch(r"data:(image/png|image/svg\+xml);base64,([A-Za-z0-9+/=]+)", a["src"])
        assert m, a["src"][:60]
        data = base64.b64decode(m.group(2), validate=True)
        assert data.startswith(b"\x89PNG\r\n\x1a\n") or b"<svg" in data[:2000]
        assert a.get("alt")
    assert not [t for t, _ in tags if t in ("script", "iframe", "object", "embed", "link")]
    for t, a in tags:  # nothing to fetch: links only to anchors of the page
        for key in ("src", "href"):
            if key in a:
                assert a[key].startswith(("data:", "#")), (t, a)
    return tags


@pytest.fixture(scope="module")
def ex():
    ex = hand_built_execution()
    ex.report["transitions"] = [_segment_dict(s) for s in ex.replay.segments]
    return ex


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


def test_the_page_is_valid_html_with_every_figure_embedded(ex, tmp_path):
    path = write_html(ex, tmp_path / "report.html")
    text = path.read_text(encoding="utf-8")
    check_page(text, figures=len(plots.drawn_figures(ex)))
    # what the page must hold
    for needed in ("Verdicts and guarantee", "Plan", "Formula and windows", "Tube certificate", "Transitions replayed",
                   "F[3,15] home", "!c U[1,8] drop", "G !obs"):
        assert needed in text, needed
    # the plan: the states reached, with their arrival times
    assert re.search(r"→ D</td><td class=\"num\">3</td><td class=\"num\">3</td><td>drop</td>", text)
    assert re.search(r"→ H</td><td class=\"num\">7</td><td class=\"num\">7</td><td>home</td>", text)


def test_user_text_is_escaped(ex):
    report = dict(ex.report, mission={"name": "<script>alert(1)</script> & co", "sha256": "0"},
                  formula="a <-> b")
    ex2 = type(ex)(report, ex.replay, ex.context, ex.formula, ex.realised, ex.satisfied)
    text = render_html(ex2, [])
    assert "<script>" not in text and "&lt;script&gt;alert(1)&lt;/script&gt; &amp; co" in text
    assert "a &lt;-&gt; b" in text


def test_figures_written_as_files_are_embedded_from_them(ex, tmp_path):
    paths = plots.save_figures(ex, tmp_path / "plots", "svg")
    entries = [plots.figure_entry(ex, p.stem, p) for p in paths]
    images = figure_images(ex, entries)
    assert [e["name"] for e, _ in images] == [p.stem for p in paths]
    assert all(uri.startswith("data:image/svg+xml;base64,") for _, uri in images)
    assert [e["path"] for e, _ in images] == [str(p) for p in paths]


def _chromium(*args, timeout=90):
    profile = tempfile.mkdtemp(prefix="tubeplan-chromium-")
    try:
        return subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={profile}", *args], capture_output=True, text=True, timeout=timeout)
    finally:
        shutil.rmtree(profile, ignore_errors=True)


# Injected into a copy of the page (the page itself has no script): after loading, count the images
# that did not decode and every resource fetched.
PROBE = """<script>
window.addEventListener("load", function () {
  var imgs = Array.prototype.slice.call(document.images);
  var broken = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); }).length;
  var fetched = performance.getEntriesByType("resource").map(function (r) { return r.name; });
  var out = document.createElement("pre");
  out.id = "probe";
  out.textContent = JSON.stringify({images: imgs.length, broken: broken, fetched: fetched});
  document.body.appendChild(out);
});
</script>"""


def browser_check(page: Path, name: str) -> dict:
    """Load ``page`` in headless Chromium: the probe's findings; a screenshot in the artefacts folder."""
    probe = page.with_name(page.stem + ".probe.html")
    probe.write_text(page.read_text(encoding="utf-8").replace("</body>", PROBE + "</body>"), encoding="utf-8")
    done = _chromium("--virtual-time-budget=10000", "--dump-dom", probe.as_uri())
    m = re.search(r'<pre id="probe">(.*?)</pre>', done.stdout, re.S)
    assert m, done.stderr[-2000:]
    found = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTIFACTS / f"{name}.png"
    _chromium(f"--screenshot={shot}", "--window-size=1280,2000", "--hide-scrollbars", page.as_uri())
    assert shot.read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
    return found


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium browser installed (Debian: apt-get install chromium)")
def test_a_browser_loads_the_page_with_no_broken_image(ex, tmp_path):
    page = write_html(ex, tmp_path / "report.html")
    found = browser_check(page, "report-hand-built")
    assert found["images"] == len(plots.drawn_figures(ex))
    assert found["broken"] == 0
    assert found["fetched"] == []  # nothing from the network, nothing from disk


@pytest.mark.slow
def test_run_writes_report_html_with_every_figure_and_every_deadline(tmp_path):
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["run", "-q", str(MISSIONS / "deadline.yaml"), "--out", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads((out / "report.json").read_text())
    page = out / "report.html"
    assert report["html"] == str(page)
    text = page.read_text(encoding="utf-8")
    check_page(text, figures=len(report["plots"]))
    # the figure list: each with its kind and span; the time series cover the whole replay
    end = max(t["end"] for t in report["transitions"])
    kinds = {f["name"]: f for f in report["figures"]}
    assert [f["path"] for f in report["figures"]] == report["plots"]
    for name in ("errors", "velocities", "inputs"):
        assert kinds[name]["kind"] == "time-series" and kinds[name]["span"] == pytest.approx([0.0, end])
    # the until's deadline is on the page and in the margins
    (until,) = [w for w in report["margins"]["windows"] if w["operator"] == "U"]
    assert until["text"] == "!mud U[4,10] goal" and until["deadline"] == 10
    assert "!mud U[4,10] goal" in text
    if CHROMIUM is not None:
        found = browser_check(page, "report-deadline")
        assert (found["broken"], found["fetched"]) == (0, [])
    # execute --html, with the WTS for the abstraction's tables; no --plots: the figures are drawn for the page
    page2 = tmp_path / "execute.html"
    result = CliRunner().invoke(cli, ["execute", "-q", str(MISSIONS / "deadline.yaml"), str(out / "run.json"),
                                      "-o", str(tmp_path / "r.json"), "--html", str(page2), "--wts",
                                      str(out / "wts.json")])
    assert result.exit_code == 0, result.output
    text = page2.read_text(encoding="utf-8")
    check_page(text, figures=len(report["plots"]))
    assert "Transitions with their durations" in text and "Rejected pairs" in text
    assert json.loads((tmp_path / "r.json").read_text())["html"] == str(page2)
