"""The main job's report end to end: ``studies/run_all.py`` (what ``make demo`` runs) writes
``report.html``, which loads in headless Chromium with every figure decoded, one per figure
link of ``report.md``; every figure it writes passes the figure check (the suite turns a
`FigureWarning` into an error). Slow: the whole main job (about 3.5 min on two cores)."""

import re
import sys
from pathlib import Path

import pytest

from test_html import _browser, _loaded

STUDIES = Path(__file__).resolve().parents[2] / "studies"


@pytest.mark.slow
def test_main_job_report_loads_with_every_figure(tmp_path):
    sys.path.insert(0, str(STUDIES))
    try:
        import run_all
    finally:
        sys.path.remove(str(STUDIES))
    out = tmp_path / "results"
    assert run_all.main(["--out", str(out)]) == 0
    md = (out / "report.md").read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert len(links) >= 15 and all((out / link).is_file() for link in links)
    page = (out / "report.html").read_text()
    assert page.count("<img ") == len(links) and 'src="data:image/png;base64,' in page
    assert page.index("<h2 id=\"summary\">") < page.index("Passive baseline")
    browser = _browser()
    if browser is None:
        pytest.skip("no Chromium on this machine: the report was written and checked, not "
                    "loaded in a browser")
    body = _loaded(browser, out / "report.html", tmp_path)
    assert f'data-images="{len(links)}"' in body and 'data-images-broken="0"' in body, body
