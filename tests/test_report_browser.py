"""The HTML report in a real headless browser (Chromium): at 360, 800 and 1,400 px the page never
scrolls sideways (wide tables scroll inside their own box), no number wraps onto a second line,
Tables 4–7 fit whole at 1,400 px, a phone shows the figures at a width their labels can be read
at, and a screenshot is taken at each width (in the test's output folder)."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest
from test_report import make_run

from ddrive.report.build import build_report
from ddrive.store.files import Store

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs a headless Chromium (Debian: apt-get install -y chromium); .ci/run installs it")

FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--hide-scrollbars", "--virtual-time-budget=3000",
]
PROBE = """<script>
window.addEventListener('load', () => {
  const doc = document.documentElement, cells = [...document.querySelectorAll('td')];
  const heights = cells.map(c => c.getBoundingClientRect().height);
  const boxes = [...document.querySelectorAll('.scroll')];
  document.body.setAttribute('data-overflow', String(doc.scrollWidth - window.innerWidth));
  document.body.setAttribute('data-cell-ratio', String(Math.max(...heights) / Math.min(...heights)));
  document.body.setAttribute('data-scrolling-boxes', String(boxes.filter(b => b.scrollWidth > b.clientWidth + 1).length));
  document.body.setAttribute('data-images', String([...document.images].filter(i => i.naturalWidth > 0).length));
  document.body.setAttribute('data-narrowest-image', String(Math.min(...[...document.images].map(i => i.getBoundingClientRect().width))));
  const paper = ['table4', 'table5', 'table6', 'table7'].map(n => document.getElementById('box-' + n));
  document.body.setAttribute('data-paper-tables-scrolling', String(paper.filter(b => b && b.scrollWidth > b.clientWidth + 1).length));
});
</script>"""


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    store = Store(tmp_path_factory.mktemp("browser"))
    make_run(store, "U", "c8", "gaussian", 0.8, 0, [1, 2, 3], success=[True, False, True], mcap=True)
    make_run(store, "U", "c3", "ou", 0.8, 0, [4e-6, 5.5e-7])
    make_run(store, "Omega", "c8", "gaussian", 1.0, 0, [10])
    return build_report(store, tmp_path_factory.mktemp("out"))


def _in_chromium(page, width: int, tmp_path, name: str) -> dict[str, float]:
    probe = tmp_path / f"{name}.html"
    probe.write_text(page.read_text().replace("</body>", PROBE + "</body>"))
    url = probe.as_uri()
    subprocess.run([CHROMIUM, *FLAGS, f"--window-size={width},1200", f"--screenshot={tmp_path / f'{name}.png'}", url], capture_output=True, timeout=120, check=True)
    dom = subprocess.run([CHROMIUM, *FLAGS, f"--window-size={width},1200", "--dump-dom", url], capture_output=True, text=True, timeout=120, check=True).stdout
    body = re.search(r"<body([^>]*)>", dom).group(1)
    values = dict(re.findall(r'data-([a-z-]+)="([^"]*)"', body))
    assert (tmp_path / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return {k: float(v) for k, v in values.items()}


@pytest.mark.parametrize("width", [360, 800, 1400])
def test_the_page_reads_at_phone_and_desktop_widths(report, width, tmp_path):
    seen = _in_chromium(report.html, width, tmp_path, f"report-{width}")
    assert seen["overflow"] <= 0, f"the page scrolls sideways by {seen['overflow']} px at {width} px"
    assert seen["cell-ratio"] < 1.5, "a table cell wrapped onto a second line"
    assert seen["images"] == len(report.figures)  # every figure loaded
    assert seen["narrowest-image"] >= min(600, width - 40), "a figure is drawn too small to read its labels"
    if width == 360:
        assert seen["scrolling-boxes"] >= 1  # the wide tables scroll inside their box instead
    if width == 1400:
        assert seen["paper-tables-scrolling"] == 0, "Tables 4-7 do not fit a 1,400 px window"


def test_the_page_has_what_a_reader_needs(report):
    page = report.html.read_text()
    assert "<meta name='viewport' content='width=device-width, initial-scale=1'>" in page
    assert "alt='fig2'" not in page and "alt='Fig. 8: mean reward per training episode" in page
    assert "<th colspan='3'>J̄_xy</th>" in page  # ours, paper and ratio grouped under their indicator
    assert "<details><summary>93 combinations have no tests</summary>" in page and page.count("<tr>") < 120  # folded, not 96 rows of 'missing'
    assert "break-all" not in page  # words are broken only where they do not fit ("pape / r")
    assert "4e-06 ±" in page or "4.0e-06" not in page  # exponents stay in one cell (white-space: nowrap)
