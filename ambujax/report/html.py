"""Self-contained HTML pages from the reports' Markdown.

Every report of ambujax is written as Markdown first (the secondary output, readable in a
terminal or a repository browser); `page` renders it to one HTML file that holds everything it
shows: the Markdown's tables become HTML tables (Python-Markdown's ``tables`` extension), and
every image the Markdown names, ``![caption](folder/figure.png)``, is read from disk and
embedded as a base64 ``data:`` URI with its caption below it — so the page opens offline,
copied or mailed on its own. A figure the Markdown names but the disk lacks is an error (a
report never silently drops a figure).

The page carries a short script that counts, once it has loaded, the images that failed to
decode and writes the counts on ``<body>`` (``data-images``, ``data-images-broken``); where one
failed it also shows a banner naming it. `tests/report/test_html.py` renders the main report in
headless Chromium and reads those counts from the page's DOM.
"""

from __future__ import annotations

import base64
import html as _html
import re
from pathlib import Path

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; max-width: 60rem;
       margin: 2rem auto; padding: 0 1rem; line-height: 1.45; color: #1b1b1b; }
h1 { border-bottom: 2px solid #2b5797; padding-bottom: .3rem; }
h2 { border-bottom: 1px solid #ccc; padding-bottom: .2rem; margin-top: 2.2rem; }
table { border-collapse: collapse; margin: .8rem 0; font-size: .88rem; display: block;
        overflow-x: auto; max-width: 100%; }
th, td { border: 1px solid #d0d0d0; padding: .25rem .5rem; }
th { background: #eef2f8; }
tr:nth-child(even) td { background: #fafafa; }
td:not(:first-child) { font-variant-numeric: tabular-nums; }
figure { margin: 1.2rem 0; text-align: center; }
figure img { max-width: 100%; height: auto; border: 1px solid #e4e4e4; }
figcaption { font-size: .85rem; color: #555; margin-top: .3rem; }
code { background: #f3f3f3; padding: 0 .2rem; border-radius: 3px; }
.broken-images { background: #fde8e8; border: 1px solid #c33; padding: .5rem 1rem; }
"""
"""The page's style sheet (inline: the page needs nothing beside itself)."""

CHECK_SCRIPT = """
window.addEventListener("load", function () {
  var imgs = Array.prototype.slice.call(document.images);
  var broken = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); });
  document.body.setAttribute("data-images", String(imgs.length));
  document.body.setAttribute("data-images-broken", String(broken.length));
  if (broken.length) {
    var div = document.createElement("div");
    div.className = "broken-images";
    div.textContent = broken.length + " figure(s) failed to load: " +
      broken.map(function (i) { return i.alt; }).join("; ");
    document.body.insertBefore(div, document.body.firstChild);
  }
});
"""
"""Counts the images that failed to decode once the page has loaded (module docstring)."""

_IMG = re.compile(r'<img alt="([^"]*)" src="([^"]+)"\s*/?>')
_MIME = {".png": "image/png", ".svg": "image/svg+xml", ".jpg": "image/jpeg",
         ".jpeg": "image/jpeg"}


def data_uri(path: Path) -> str:
    """The file at `path` as a base64 ``data:`` URI (PNG, SVG or JPEG)."""
    path = Path(path)
    mime = _MIME.get(path.suffix.lower())
    if mime is None:
        raise ValueError(f"figure {path} has the suffix {path.suffix!r}; the reports embed "
                         f"{', '.join(_MIME)} files.")
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _embed(body: str, base: Path) -> str:
    """Every ``<img>`` of the rendered Markdown embedded (a ``data:`` URI) in a `<figure>` with
    its alt text as the caption."""

    def one(m):
        alt, src = m.group(1), m.group(2)
        if src.startswith("data:"):
            return m.group(0)
        path = base / src
        if not path.is_file():
            raise FileNotFoundError(f"the report names the figure {src!r}, which is not in "
                                    f"{base}; run the study that writes it first.")
        return (f'<figure><img alt="{alt}" src="{data_uri(path)}">'
                f"<figcaption>{alt}</figcaption></figure>")

    body = _IMG.sub(one, body)
    # Python-Markdown wraps a lone image in a paragraph; a figure is not a paragraph's content.
    return re.sub(r"<p>\s*(<figure>.*?</figure>)\s*</p>", r"\1", body, flags=re.S)


def page(markdown_text: str, *, title: str, base: Path) -> str:
    """A self-contained HTML page of `markdown_text` (see the module docstring): figures are
    read relative to the folder `base` and embedded; `title` is the page's title."""
    import markdown

    # tables: the reports' tables; toc: ids on the headings, so sections can be linked to.
    body = markdown.markdown(markdown_text, extensions=["tables", "toc"], output_format="html")
    body = _embed(body, Path(base))
    return "\n".join([
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_html.escape(title)}</title>", f"<style>{STYLE}</style>",
        f"<script>{CHECK_SCRIPT}</script>", "</head><body>", body, "</body></html>", ""])


def write_page(path, markdown_text: str, *, title: str, base: Path | None = None) -> Path:
    """Write `page` of `markdown_text` to `path` atomically (figures relative to `base`,
    by default the page's folder); returns the path."""
    from ..io import atomic_write_text

    path = Path(path)
    return atomic_write_text(path, page(markdown_text, title=title,
                                        base=path.parent if base is None else base))
