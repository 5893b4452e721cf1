"""Run report: ``index.html`` in a run directory, readable by a person, built from ``manifest.json``.

The page is self-contained (inline CSS and one small inline script, no network): images are PNG files
next to it and every link is relative, so the run folder can be zipped, moved or served as is. It shows
the run summary (input, resolved config, versions), one table per stage (status, seconds, key,
metrics), each stage's preview, the develop energy history, the flattened pieces coloured by their log
area distortion, thumbnails of the cut sheets, and links to every output file. Stages missing from the
manifest are left out. Plots are drawn with matplotlib (Agg) into ``report/`` and are byte-deterministic;
every file is written atomically (temporary file, then ``os.replace``).

``write_run_report(run_dir)`` (re)writes the report and returns the path of ``index.html``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

from pipeline.reports.html import CSS, SCRIPT, atomic_write, escape, fmt, href, sort_value
from pipeline.reports.plots import plot_history, plot_uv_pieces

REPORT_DIR = "report"
ENERGY_PNG = "energy.png"
PIECES_PNG = "pieces.png"

# extension -> label in the output-file list (anything else is listed under its own extension)
FILE_KINDS = {
    ".dxf": "DXF", ".svg": "SVG", ".pdf": "PDF", ".step": "STEP", ".stp": "STEP", ".iges": "IGES",
    ".igs": "IGES", ".cl": "CL", ".apt": "CL (APT)", ".csv": "CSV", ".png": "PNG", ".json": "JSON",
    ".ply": "PLY", ".obj": "OBJ", ".npz": "NPZ",
}


# -- HTML -----------------------------------------------------------------------------------------
def _config_text(config: Any) -> str:
    try:
        import yaml

        return yaml.safe_dump(config, sort_keys=False, default_flow_style=None, width=100)
    except Exception:  # not plain data: fall back to JSON
        return json.dumps(config, indent=2, default=str)


def _kv_table(rows: list[tuple[str, Any]], cls: str = "kv") -> str:
    body = "".join(f"<tr><th>{escape(k)}</th><td>{escape(fmt(v))}</td></tr>" for k, v in rows)
    return f'<table class="{cls}"><tbody>{body}</tbody></table>'


def _img(rel: str, alt: str, cls: str = "") -> str:
    c = f' class="{cls}"' if cls else ""
    return f'<a href="{href(rel)}"><img src="{href(rel)}" alt="{escape(alt)}"{c} loading="eager"></a>'


# -- sections -------------------------------------------------------------------------------------
def _artifact_paths(run_dir: Path, rec: dict) -> list[str]:
    return [p for p in rec.get("artifacts", []) if (run_dir / p).is_file()]


def _summary_section(manifest: dict) -> str:
    cfg = manifest.get("config", {}) or {}
    stages = manifest.get("stages", {}) or {}
    total = sum(float(r.get("seconds", 0) or 0) for r in stages.values())
    compute = sum(float(r.get("compute_seconds", 0) or 0) for r in stages.values())
    rows = [("run", manifest.get("run", "")), ("input", cfg.get("input", "")),
            ("input key", manifest.get("input_key", "")), ("config source", manifest.get("config_source", "")),
            ("stages", ", ".join(stages) or "none"),
            ("ran / cached", f"{sum(r.get('status') == 'ran' for r in stages.values())} / "
                             f"{sum(r.get('status') == 'cached' for r in stages.values())}"),
            ("wall seconds (this run)", round(total, 3)), ("compute seconds (cache entries)", round(compute, 3))]
    versions = manifest.get("versions", {}) or {}
    out = ['<section id="summary"><h2>Run summary</h2>', _kv_table(rows)]
    out.append("<h3>Configuration (resolved)</h3>")
    out.append(f"<pre>{escape(_config_text(cfg))}</pre>")
    if versions:
        out.append("<h3>Versions</h3>")
        out.append(_kv_table(list(versions.items())))
    out.append("</section>")
    return "\n".join(out)


def _overview_table(manifest: dict) -> str:
    head = "".join(f"<th>{h}</th>" for h in ("stage", "status", "seconds", "compute seconds", "key", "metrics", "files"))
    rows = []
    for name, rec in manifest.get("stages", {}).items():
        status = rec.get("status", "")
        sec, comp = rec.get("seconds"), rec.get("compute_seconds")
        rows.append(
            f'<tr><td><a href="#stage-{escape(name)}">{escape(name)}</a></td>'
            f'<td class="status-{escape(status)}">{escape(status)}</td>'
            f'<td class="num" data-sort="{sort_value(sec)}">{escape(fmt(sec))}</td>'
            f'<td class="num" data-sort="{sort_value(comp)}">{escape(fmt(comp))}</td>'
            f'<td><code title="{escape(rec.get("key", ""))}">{escape(str(rec.get("key", ""))[:12])}</code></td>'
            f'<td class="num" data-sort="{len(rec.get("metrics", {}))}">{len(rec.get("metrics", {}))}</td>'
            f'<td class="num" data-sort="{len(rec.get("artifacts", []))}">{len(rec.get("artifacts", []))}</td></tr>')
    return (f'<section id="stages"><h2>Stages</h2><table class="sortable" id="stage-table"><thead><tr>{head}</tr>'
            f'</thead><tbody>{"".join(rows)}</tbody></table></section>')


def _stage_section(run_dir: Path, name: str, rec: dict) -> str:
    info = [("status", rec.get("status")), ("seconds (this run)", rec.get("seconds")),
            ("compute seconds", rec.get("compute_seconds")), ("key", rec.get("key"))]
    metrics = rec.get("metrics", {}) or {}
    mrows = "".join(f'<tr><td>{escape(k)}</td><td class="num" data-sort="{sort_value(v)}">{escape(fmt(v))}</td></tr>'
                    for k, v in metrics.items())
    mtable = (f'<div class="metrics"><table class="sortable metrics-table"><thead><tr><th>metric</th><th>value</th>'
              f'</tr></thead><tbody>{mrows}</tbody></table></div>') if metrics else "<p>no metrics</p>"
    preview = rec.get("preview")
    pic = _img(preview, f"{name} preview", "preview") if preview and (run_dir / preview).is_file() else ""
    return (f'<section id="stage-{escape(name)}"><h3>{escape(name)}</h3><div class="stage"><div class="tables">'
            f'{_kv_table(info)}<h4>metrics</h4>{mtable}</div><div>{pic}</div></div></section>')


def _plot_section(run_dir: Path, manifest: dict) -> tuple[str, list[str]]:
    """Energy history and flat pieces plots; returns the HTML and the PNGs written (relative paths)."""
    from pipeline.artifacts import load_artifact

    stages = manifest.get("stages", {})
    out, written = [], []

    def attempt(title: str, stage: str, png: str, draw: Callable[[Any, Path], None]) -> None:
        if stage not in stages or not (run_dir / stage / "artifact" / "artifact.json").is_file():
            return
        rel = f"{REPORT_DIR}/{png}"
        # A plot is a function of its stage's artifact: keep it while the stage's cache key is the same
        # (the engine carries report/ over from the previous run), so a cached rerun draws nothing.
        stamp = run_dir / f"{rel}.key"
        key = str(stages[stage].get("key", ""))
        fresh = key and (run_dir / rel).is_file() and stamp.is_file() and stamp.read_text() == key
        try:
            if not fresh:
                draw(load_artifact(run_dir / stage / "artifact"), run_dir / rel)
                atomic_write(stamp, lambda tmp: tmp.write_text(key))
        except Exception as exc:  # the report must still be written; say what is missing and why
            out.append(f'<h3>{escape(title)}</h3><p class="note">could not draw: {escape(type(exc).__name__)}: {escape(exc)}</p>')
            return
        written.append(rel)
        out.append(f'<h3>{escape(title)}</h3>{_img(rel, title, "plot")}')

    def draw_energy(art, path):
        if "history" not in art.arrays:
            raise KeyError("the develop artifact has no 'history' array")
        plot_history(art.arrays["history"], path)

    def draw_pieces(art, path):
        plot_uv_pieces(art.vertex_fields["uv"], art.F, art.face_fields["piece"], art.face_fields["log_area_ratio"],
                    path, art.arrays.get("boundary_edges"))

    attempt("Develop energy history", "develop", ENERGY_PNG, draw_energy)
    attempt("Flattened pieces (log area distortion)", "flatten", PIECES_PNG, draw_pieces)
    if not out:
        return "", written
    return '<section id="plots"><h2>Plots</h2>' + "\n".join(out) + "</section>", written


def _sheet_section(run_dir: Path, manifest: dict) -> str:
    thumbs = []
    for name, rec in manifest.get("stages", {}).items():
        for rel in _artifact_paths(run_dir, rec):
            if rel.startswith(f"{name}/files/") and rel.lower().endswith(".png"):
                label = rel[len(f"{name}/files/"):]
                thumbs.append(f"<figure>{_img(rel, label)}<figcaption>{escape(name)}: {escape(label)}</figcaption></figure>")
    if not thumbs:
        return ""
    return f'<section id="sheets"><h2>Sheets and pictures</h2><div class="thumbs">{"".join(thumbs)}</div></section>'


def _files_section(run_dir: Path, manifest: dict) -> str:
    parts = []
    for name, rec in manifest.get("stages", {}).items():
        paths = _artifact_paths(run_dir, rec)
        if not paths:
            continue
        items = []
        for rel in paths:
            ext = Path(rel).suffix.lower()
            kind = FILE_KINDS.get(ext, ext.lstrip(".").upper() or "file")
            size = (run_dir / rel).stat().st_size
            items.append(f'<li><a href="{href(rel)}">{escape(rel)}</a> <small>({escape(kind)}, {size:,} bytes)</small></li>')
        parts.append(f"<h3>{escape(name)}</h3><ul class=\"files\">{''.join(items)}</ul>")
    extra = '<p><a href="manifest.json">manifest.json</a></p>' if (run_dir / "manifest.json").is_file() else ""
    return f'<section id="files"><h2>Output files</h2>{extra}{"".join(parts)}</section>'


def render_html(run_dir: Path, manifest: dict, plots_html: str) -> str:
    run = manifest.get("run", run_dir.name)
    stages = manifest.get("stages", {})
    nav = ['<a href="#summary">summary</a>', '<a href="#stages">stages</a>']
    if plots_html:
        nav.append('<a href="#plots">plots</a>')
    sheets = _sheet_section(run_dir, manifest)
    if sheets:
        nav.append('<a href="#sheets">sheets</a>')
    nav.append('<a href="#files">files</a>')
    stage_html = "\n".join(_stage_section(run_dir, n, r) for n, r in stages.items())
    body = "\n".join([
        f"<header><h1>devfab run: {escape(run)}</h1><p>{escape(manifest.get('config', {}).get('input', ''))}</p></header>",
        f"<nav>{' '.join(nav)}</nav>", "<main>",
        _summary_section(manifest), _overview_table(manifest),
        f'<section id="stage-details"><h2>Stage details</h2>{stage_html}</section>' if stages else "",
        plots_html, sheets, _files_section(run_dir, manifest), "</main>"])
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>devfab run {escape(run)}</title>"
            f"<style>{CSS}</style></head>\n<body>\n{body}\n<script>{SCRIPT}</script>\n</body></html>\n")


def write_run_report(run_dir: Path) -> Path:
    """Write ``run_dir/index.html`` (and its plots in ``run_dir/report/``) from ``run_dir/manifest.json``."""
    run_dir = Path(run_dir)
    manifest_path = run_dir / "manifest.json"
    if not manifest_path.is_file():
        raise FileNotFoundError(f"{run_dir}: no manifest.json; is this a devfab run directory?")
    manifest = json.loads(manifest_path.read_text())
    plots_html, written = _plot_section(run_dir, manifest)
    for png in (ENERGY_PNG, PIECES_PNG):  # a plot whose stage is gone must not linger
        rel = f"{REPORT_DIR}/{png}"
        if rel not in written:
            (run_dir / rel).unlink(missing_ok=True)
            (run_dir / f"{rel}.key").unlink(missing_ok=True)
    page = render_html(run_dir, manifest, plots_html)
    target = run_dir / "index.html"
    atomic_write(target, lambda tmp: tmp.write_text(page, encoding="utf-8"))
    return target
