"""The self-contained HTML report (`ambujax.report.html`): figures embedded, tables rendered, a
missing figure refused, and the page loaded in headless Chromium with every image decoded."""

import base64
import re
import shutil
import subprocess

import numpy as np
import pytest

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ambujax.report import html, plots  # noqa: E402

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def _browser():
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """A report as the studies write it: Markdown with a table and two real figures."""
    out = tmp_path_factory.mktemp("report")
    (out / "sub").mkdir()
    for path, title in ((out / "sub" / "ride.png", "a ride"), (out / "tr.png", "response")):
        fig, ax = plt.subplots()
        t = np.linspace(0.0, 1.0, 50)
        ax.plot(t, np.sin(2 * np.pi * t), label="stroke")
        ax.set(title=title, xlabel="time (s)", ylabel="stroke (mm)")
        plots.save_figure(fig, path)
    text = "\n".join([
        "# Report", "", "## Summary", "", "| ride | a_w (m/s²) |", "|---|---:|",
        "| watt | 0.1234 |", "", "![A ride: displacement, acceleration, stroke, force](sub/ride.png)",
        "", "![Transmissibility](tr.png)", ""])
    path = html.write_page(out / "report.html", text, title="test report")
    return path, out


def test_figures_are_embedded_and_tables_rendered(report):
    path, out = report
    page = path.read_text()
    srcs = re.findall(r'<img [^>]*src="([^"]+)"', page)
    assert len(srcs) == 2 and all(s.startswith("data:image/png;base64,") for s in srcs)
    # The embedded bytes are the figure files' bytes: the page needs nothing beside itself.
    assert base64.b64decode(srcs[0].split(",", 1)[1]) == (out / "sub" / "ride.png").read_bytes()
    assert "<table>" in page and "<th>ride</th>" in page and "0.1234" in page
    assert "<figcaption>A ride: displacement, acceleration, stroke, force</figcaption>" in page


def test_a_missing_figure_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.png"):
        html.page("![lost](nowhere.png)", title="t", base=tmp_path)


def _loaded(browser, path, tmp_path):
    """The page's ``<body>`` after Chromium has loaded it and run its image check."""
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}",
           "--virtual-time-budget=10000", "--dump-dom", path.resolve().as_uri()]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    body = re.search(r"<body[^>]*>", done.stdout)
    assert body, f"Chromium printed no page (exit {done.returncode}): {done.stderr[-500:]}"
    return body.group(0)


def test_report_loads_in_chromium_with_every_image(report, tmp_path):
    browser = _browser()
    if browser is None:
        pytest.skip("no Chromium on this machine (make test installs Debian's chromium where "
                    "it runs as root; apt-get install chromium): the browser check is skipped")
    path, out = report
    body = _loaded(browser, path, tmp_path)
    assert 'data-images="2"' in body and 'data-images-broken="0"' in body, body
    # The same check sees a figure that does not decode.
    broken = out / "broken.html"
    broken.write_text(path.read_text().replace("data:image/png;base64,", "data:image/png;base64,AAAA", 1))
    body = _loaded(browser, broken, tmp_path)
    assert 'data-images-broken="1"' in body, body
