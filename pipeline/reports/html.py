"""What the run report and the sweep report share: atomic file writes, HTML escaping and number
formatting, the page's inline CSS and script, and byte-deterministic matplotlib figures.

Every page is self-contained (inline CSS and one small inline script, no network); every file is
written atomically (a temporary file next to the target, then ``os.replace``), so a reader never sees
a half-written page or picture.
"""

from __future__ import annotations

import math
import os
import tempfile
from html import escape as html_escape
from pathlib import Path
from typing import Any, Callable
from urllib.parse import quote

DPI = 100


# -- atomic files ---------------------------------------------------------------------------------
def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Call ``write(tmp)`` on a temporary file next to ``path``, then move it into place (mode 644).

    Inputs: ``path`` the target file (its folder is created), ``write`` a function that fills the
    temporary file it is given. On any error the temporary file is removed and ``path`` is untouched.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


# -- figures --------------------------------------------------------------------------------------
def new_figure(size: tuple[float, float]):
    """A matplotlib ``Figure`` of ``size`` inches at :data:`DPI`, on the Agg backend (no pyplot state)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return Figure(figsize=size, dpi=DPI)


def save_figure(fig, path: Path) -> None:
    """Write ``fig`` to ``path`` as PNG atomically, with no software/time metadata: equal figures give
    equal bytes."""
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=DPI, metadata={"Software": None}))


# -- HTML text ------------------------------------------------------------------------------------
def escape(x: Any) -> str:
    """``str(x)`` escaped for HTML text and attribute values (quotes included)."""
    return html_escape(str(x), quote=True)


def href(rel: str) -> str:
    """A relative path as an escaped, percent-encoded ``href``/``src`` value (``/`` kept)."""
    return escape(quote(rel, safe="/"))


def fmt(v: Any) -> str:
    """A metric value as a person reads it: ``—`` for None, integral floats without ``.0``, other
    floats to 6 significant digits, ``NaN``/``∞`` spelled out, booleans lower-case."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "NaN"
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        if v == int(v) and abs(v) < 1e15:
            return str(int(v))
        return f"{v:.6g}"
    return str(v)


def sort_value(v: Any) -> str:
    """The ``data-sort`` attribute of a table cell: the exact float of a number (so the script sorts
    numerically), empty for anything else (booleans and NaN included)."""
    return escape(repr(float(v))) if isinstance(v, (int, float)) and not isinstance(v, bool) and v == v else ""


# -- page style and script ------------------------------------------------------------------------
CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;color:#222;background:#fafafa}
header{background:#263238;color:#fff;padding:14px 24px}header h1{margin:0;font-size:22px}
header p{margin:4px 0 0;color:#b0bec5;font-size:13px}
nav{padding:6px 24px;background:#eceff1;font-size:13px}nav a{margin-right:12px}
main{padding:8px 24px 40px;max-width:1400px}
h2{border-bottom:2px solid #cfd8dc;padding-bottom:4px;margin-top:28px}h3{margin:18px 0 6px}
table{border-collapse:collapse;font-size:13px;background:#fff}
th,td{border:1px solid #ddd;padding:3px 8px;text-align:left;vertical-align:top}
table.kv th{background:#f3f5f6;font-weight:600;white-space:nowrap}
table.sortable thead th{background:#e3e8eb;cursor:pointer;user-select:none}
table.sortable thead th:after{content:" \\2195";color:#90a4ae}
td.num{text-align:right;font-variant-numeric:tabular-nums}
code,pre{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:12px}
pre{background:#fff;border:1px solid #ddd;padding:8px;overflow:auto;max-height:420px}
.status-ran{color:#1b5e20;font-weight:600}.status-cached{color:#0d47a1;font-weight:600}
.stage{display:flex;flex-wrap:wrap;gap:18px;align-items:flex-start}
.stage .tables{flex:0 1 560px}.stage img.preview{max-width:600px;width:100%;border:1px solid #ccc;background:#fff}
img.plot{max-width:900px;width:100%;border:1px solid #ccc;background:#fff}
.thumbs{display:flex;flex-wrap:wrap;gap:12px}.thumbs figure{margin:0;text-align:center;font-size:12px}
.thumbs img{height:220px;border:1px solid #ccc;background:#fff}
.metrics{max-height:360px;overflow:auto;display:inline-block}
.note{color:#b71c1c}ul.files{columns:2;font-size:13px}
"""
"""Inline style sheet shared by the run and sweep pages (a page may append its own rules)."""

SCRIPT = """
(function(){
  function cellValue(td){var s=td.getAttribute('data-sort');return s!==null&&s!==''?parseFloat(s):td.textContent.trim();}
  document.querySelectorAll('table.sortable').forEach(function(table){
    table.querySelectorAll('thead th').forEach(function(th,col){
      th.addEventListener('click',function(){
        var tbody=table.tBodies[0],rows=Array.prototype.slice.call(tbody.rows);
        var asc=th.getAttribute('data-dir')!=='asc';th.setAttribute('data-dir',asc?'asc':'desc');
        rows.sort(function(a,b){var x=cellValue(a.cells[col]),y=cellValue(b.cells[col]);
          var c=(typeof x==='number'&&typeof y==='number')?x-y:String(x).localeCompare(String(y));return asc?c:-c;});
        rows.forEach(function(r){tbody.appendChild(r);});
      });
    });
  });
  function checkImages(){
    var imgs=Array.prototype.slice.call(document.images);
    var bad=imgs.filter(function(i){return !(i.complete&&i.naturalWidth>0);});
    document.body.setAttribute('data-images-total',String(imgs.length));
    document.body.setAttribute('data-images-failed',bad.map(function(i){return i.getAttribute('src');}).join(' '));
    document.body.setAttribute('data-images',bad.length?'failed':'ok');
  }
  if(document.readyState==='complete'){checkImages();}else{window.addEventListener('load',checkImages);}
})();
"""
"""Inline script of every page: click a ``table.sortable`` header to sort by that column (numerically
by ``data-sort`` where given), and mark ``<body data-images="ok|failed">`` once the page has loaded
(what the headless-browser tests read)."""
