"""Run report: ``index.html`` in a run directory, readable by a person, built from ``manifest.json``.

The page leads with the result: the handful of numbers a user asks first (:func:`headline_numbers`:
pieces, sheets, sheet utilisation, DAF, Hausdorff distance, milling deviation and twist, time), then
the pictures of what was made (the assembled model coloured by piece, the cut sheets, the milling
surfaces), then the figures each stage draws for the report (:mod:`pipeline.reports.figures`), and
below those the run summary, resolved config, versions, one table per stage (status, seconds, key,
metrics, preview) and links to every output file. Whatever a run does not have (a run stopped with
``--until``, a stage left out of the manifest) is left out of the page.

The page is self-contained (inline CSS and one small inline script, no network): images are PNG files
in the run folder and every link is relative, so the folder can be zipped, moved or served as is.
Figures are byte-deterministic; every file is written atomically (temporary file, then ``os.replace``).

``write_run_report(run_dir)`` (re)writes the report and returns the path of ``index.html``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from pipeline.reports.figures import StageFigure, stage_figures
from pipeline.reports.html import CSS, SCRIPT, atomic_write, escape, fmt, href, sort_value

# extension -> label in the output-file list (anything else is listed under its own extension)
FILE_KINDS = {
    ".dxf": "DXF", ".svg": "SVG", ".pdf": "PDF", ".step": "STEP", ".stp": "STEP", ".iges": "IGES",
    ".igs": "IGES", ".cl": "CL", ".apt": "CL (APT)", ".csv": "CSV", ".png": "PNG", ".json": "JSON",
    ".ply": "PLY", ".obj": "OBJ", ".npz": "NPZ",
}
ASSEMBLY_PNG = ("sheets", "files/assembly.png")     # (stage, file): the assembled model coloured by piece
SHEET_PNGS = ("sheets", "files/sheets/")            # (stage, folder): one thumbnail per cut sheet
SURFACES_STAGE = "milling"                          # its preview shows the milling surfaces

RUN_CSS = """
header{display:flex;justify-content:space-between;align-items:flex-end;gap:24px;flex-wrap:wrap}
header .run-status{font-size:13px;color:#cfd8dc;text-align:right}
nav{position:sticky;top:0;z-index:1;border-bottom:1px solid #cfd8dc}
h2{font-size:18px;color:#263238;letter-spacing:.01em}
.headline{display:grid;grid-template-columns:repeat(auto-fill,minmax(142px,1fr));gap:10px;margin:14px 0 20px}
.card{background:#fff;border:1px solid #dde3e6;border-top:3px solid #78909c;padding:8px 12px 10px}
.card .label{font-size:11px;text-transform:uppercase;letter-spacing:.06em;color:#546e7a}
.card .value{font-size:26px;font-weight:600;color:#17232a;font-variant-numeric:tabular-nums;margin-top:2px;
  white-space:nowrap}
.card .unit{font-size:14px;font-weight:400;color:#546e7a;margin-left:3px}
.card .detail{font-size:11px;color:#78909c;margin-top:3px;line-height:1.3}
.card.src-sheets,.card.src-flatten{border-top-color:#00897b}.card.src-develop{border-top-color:#3949ab}
.card.src-milling{border-top-color:#ef6c00}
.pictures{display:grid;grid-template-columns:minmax(0,11fr) minmax(0,9fr);gap:16px;align-items:start}
.pictures.single{grid-template-columns:minmax(0,1fr);max-width:820px}
.pictures .side{display:flex;flex-direction:column;gap:16px}
figure.pic{margin:0;background:#fff;border:1px solid #dde3e6;padding:8px}
figure.pic img{display:block;width:100%;height:auto}
figcaption{font-size:12px;color:#546e7a;padding:6px 2px 0}figcaption b{color:#263238;font-weight:600}
.sheet-thumbs{display:flex;flex-wrap:wrap;gap:10px}
.sheet-thumbs a{flex:0 0 auto}
figure.pic .sheet-thumbs img{display:block;width:auto;height:260px;border:1px solid #cfd8dc;background:#fff}
.figures{display:grid;grid-template-columns:repeat(auto-fill,minmax(440px,1fr));gap:16px;align-items:start}
.figures .fig-note{background:#fff;border:1px solid #ef9a9a;padding:10px 12px;font-size:13px}.fig-note p{margin:6px 0 0}
.details{display:flex;flex-wrap:wrap;gap:24px;align-items:flex-start}.details .config{flex:1 1 560px;min-width:0}
.stage-card{background:#fff;border:1px solid #dde3e6;padding:4px 14px 12px;margin:12px 0}
.stage-card h3 small{font-weight:400;color:#607d8b;font-size:13px;margin-left:8px}
.stage-card .stage{display:grid;grid-template-columns:minmax(0,1fr) minmax(0,1.1fr);gap:18px}
.stage-card table.kv td{word-break:break-all}.stage-card .stage img.preview{max-width:100%;border-color:#dde3e6}.stage-card h4{margin:12px 0 4px;font-size:13px}
"""


# -- headline numbers -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Headline:
    """One number at the top of the report: ``label``, the exact ``value`` (from the manifest), how it
    is shown (``number`` and ``unit``), a short ``detail`` line, and its ``source`` (``stage.metric``,
    or ``run`` for the run's own totals)."""

    label: str
    value: float
    number: str
    unit: str
    detail: str
    source: str


def _metric(stages: Mapping[str, dict], stage: str, name: str) -> float | None:
    v = (stages.get(stage) or {}).get("metrics", {}).get(name)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def _number(v: float, spec: str) -> str:
    return format(v, spec) if math.isfinite(v) else fmt(v)


def duration(seconds: float) -> tuple[str, str]:
    """``(number, unit)`` of a duration: seconds to one decimal below two minutes, else minutes."""
    return (f"{seconds:.1f}", "s") if seconds < 120 else (f"{seconds / 60:.1f}", "min")


def headline_numbers(manifest: dict) -> list[Headline]:
    """The numbers a user asks first, those the run has, in this order: pieces (sheets, else flatten),
    sheets, sheet utilisation, DAF and Hausdorff distance over the diagonal (develop), largest
    deviation and twist of the milling surfaces, and the run's total time (wall seconds of this run;
    the detail gives the compute seconds of its cache entries)."""
    stages = manifest.get("stages") or {}
    out: list[Headline] = []

    def add(label: str, stage: str, name: str, scale: float, spec: str, unit: str, detail: str = "") -> None:
        v = _metric(stages, stage, name)
        if v is not None:
            out.append(Headline(label, v, _number(scale * v, spec), unit, detail, f"{stage}.{name}"))

    def mean(stage: str, name: str, spec: str, unit: str) -> str:
        v = _metric(stages, stage, name)
        return f"largest; mean {_number(v, spec)}{unit}" if v is not None else "largest"

    piece_stage = "sheets" if _metric(stages, "sheets", "pieces") is not None else "flatten"
    add("pieces", piece_stage, "pieces", 1, ".0f", "", "to cut and glue" if piece_stage == "sheets"
        else "flattened")
    sheet = ((manifest.get("config") or {}).get("sheets") or {}).get("sheet")
    add("sheets", "sheets", "sheets", 1, ".0f", "", f"{sheet} format" if isinstance(sheet, str) else "")
    add("sheet utilisation", "sheets", "utilisation", 100, ".1f", "%", "pieces and tabs over sheet area")
    add("DAF", "develop", "daf", 100, ".1f", "%", "developable area fraction")
    add("Hausdorff", "develop", "hausdorff_over_diag", 100, ".2f", "%", "of the bounding-box diagonal")
    add("deviation", "milling", "deviation_max_mm", 1, ".2f", "mm", mean("milling", "deviation_mean_mm", ".2f", " mm"))
    add("twist", "milling", "twist_max_deg", 1, ".1f", "°", mean("milling", "twist_mean_deg", ".1f", "°"))
    if stages:
        wall = round(sum(float(r.get("seconds") or 0) for r in stages.values()), 3)
        compute = sum(float(r.get("compute_seconds") or 0) for r in stages.values())
        cached = sum(r.get("status") == "cached" for r in stages.values())
        number, unit = duration(wall)
        detail = f"{len(stages) - cached} ran, {cached} cached; {compute:.1f} s of compute"
        out.append(Headline("time", wall, number, unit, detail, "run"))
    return out


def _headline_section(manifest: dict) -> str:
    cards = []
    for h in headline_numbers(manifest):
        stage = h.source.split(".")[0]
        cards.append(
            f'<div class="card src-{escape(stage)}" data-source="{escape(h.source)}" data-value="{sort_value(h.value)}"'
            f' title="{escape(h.source)} = {escape(fmt(h.value))}"><div class="label">{escape(h.label)}</div>'
            f'<div class="value">{escape(h.number)}<span class="unit">{escape(h.unit)}</span></div>'
            f'<div class="detail">{escape(h.detail)}</div></div>')
    return f'<div class="headline" id="headline">{"".join(cards)}</div>' if cards else ""


# -- pictures -------------------------------------------------------------------------------------
def _artifact_paths(run_dir: Path, rec: dict) -> list[str]:
    return [p for p in rec.get("artifacts", []) if (run_dir / p).is_file()]


def _img(rel: str, alt: str, cls: str = "") -> str:
    c = f' class="{cls}"' if cls else ""
    return f'<a href="{href(rel)}"><img src="{href(rel)}" alt="{escape(alt)}"{c} loading="eager"></a>'


def _picture(rel: str, title: str, caption: str = "") -> str:
    text = f"<b>{escape(title)}</b>" + (f" · {escape(caption)}" if caption else "")
    return f'<figure class="pic">{_img(rel, title)}<figcaption>{text}</figcaption></figure>'


@dataclass(frozen=True)
class ResultPictures:
    """What the run made, as files relative to the run folder: ``assembly`` (the model coloured by
    piece), ``sheets`` (the cut-sheet thumbnails, in order), ``surfaces`` (the milling preview); when
    the run has none of them, ``latest`` is ``(stage, preview)`` of its last stage with a preview."""

    assembly: str | None = None
    sheets: tuple[str, ...] = ()
    surfaces: str | None = None
    latest: tuple[str, str] | None = None

    @property
    def files(self) -> set[str]:
        """Every file shown among the result pictures."""
        return {f for f in (self.assembly, self.surfaces, self.latest and self.latest[1]) if f} | set(self.sheets)


def result_pictures(run_dir: Path, manifest: dict) -> ResultPictures:
    """The :class:`ResultPictures` of the run in ``run_dir`` described by ``manifest``."""
    stages = manifest.get("stages") or {}
    files = {name: _artifact_paths(run_dir, rec) for name, rec in stages.items()}
    stage, rel = ASSEMBLY_PNG
    assembly = f"{stage}/{rel}" if f"{stage}/{rel}" in files.get(stage, ()) else None
    stage, folder = SHEET_PNGS
    sheets = tuple(sorted(p for p in files.get(stage, ()) if p.startswith(f"{stage}/{folder}")
                          and p.lower().endswith(".png")))
    preview = (stages.get(SURFACES_STAGE) or {}).get("preview")
    surfaces = preview if preview and (run_dir / preview).is_file() else None
    latest = None
    if not (assembly or sheets or surfaces):
        previews = [(n, r["preview"]) for n, r in stages.items() if r.get("preview") and (run_dir / r["preview"]).is_file()]
        latest = previews[-1] if previews else None
    return ResultPictures(assembly, sheets, surfaces, latest)


def _pictures_section(manifest: dict, pics: ResultPictures) -> str:
    stages = manifest.get("stages") or {}
    blocks = []
    if pics.assembly:
        n = _metric(stages, ASSEMBLY_PNG[0], "pieces")
        blocks.append(_picture(pics.assembly, "Assembled model",
                               f"{int(n)} pieces, coloured by piece" if n is not None else "coloured by piece"))
    if pics.sheets:
        thumbs = "".join(_img(rel, Path(rel).stem) for rel in pics.sheets)
        names = ", ".join(Path(rel).stem for rel in pics.sheets)
        blocks.append(f'<figure class="pic"><div class="sheet-thumbs">{thumbs}</div><figcaption><b>Cut sheets</b>'
                      f' · {escape(names)} (click for full size; DXF, SVG and PDF below)</figcaption></figure>')
    if pics.surfaces:
        n = _metric(stages, SURFACES_STAGE, "surfaces")
        blocks.append(_picture(pics.surfaces, "Milling surfaces",
                               f"{int(n)} ruled surfaces with their rulings" if n is not None else ""))
    if pics.latest:
        name, rel = pics.latest
        blocks.append(_picture(rel, f"{name} preview", "the last stage of this run"))
    if not blocks:
        return ""
    if len(blocks) == 1:
        return f'<div class="pictures single">{blocks[0]}</div>'
    return f'<div class="pictures">{blocks[0]}<div class="side">{"".join(blocks[1:])}</div></div>'


def _figures_section(run_dir: Path, manifest: dict, figures: list[StageFigure], shown: set[str]) -> str:
    items = []
    for f in figures:
        if f.path is None:
            items.append(f'<div class="fig-note" data-stage="{escape(f.stage)}"><b>{escape(f.title)}</b>'
                         f'<p class="note">{escape(f.note)}</p></div>')
        else:
            items.append(_picture(f.path, f.title, f.stage))
    for name, rec in (manifest.get("stages") or {}).items():  # any other picture a stage wrote
        for rel in _artifact_paths(run_dir, rec):
            if rel.startswith(f"{name}/files/") and rel.lower().endswith(".png") and rel not in shown:
                items.append(_picture(rel, rel[len(f"{name}/files/"):], name))
    if not items:
        return ""
    return f'<section id="figures"><h2>Figures</h2><div class="figures">{"".join(items)}</div></section>'


# -- run details ----------------------------------------------------------------------------------
def _config_text(config: Any) -> str:
    try:
        import yaml

        return yaml.safe_dump(config, sort_keys=False, default_flow_style=None, width=100)
    except Exception:  # not plain data: fall back to JSON
        return json.dumps(config, indent=2, default=str)


def _kv_table(rows: list[tuple[str, Any]], cls: str = "kv") -> str:
    body = "".join(f"<tr><th>{escape(k)}</th><td>{escape(fmt(v))}</td></tr>" for k, v in rows)
    return f'<table class="{cls}"><tbody>{body}</tbody></table>'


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
    out = ['<section id="summary"><h2>Run</h2>', _kv_table(rows), '<div class="details"><div class="config">',
           "<h3>Configuration (resolved)</h3>", f"<pre>{escape(_config_text(cfg))}</pre></div>"]
    if versions:
        out.append(f"<div><h3>Versions</h3>{_kv_table(list(versions.items()))}</div>")
    out.append("</div></section>")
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
    status = rec.get("status", "")
    return (f'<section id="stage-{escape(name)}" class="stage-card"><h3>{escape(name)}<small class="status-'
            f'{escape(status)}">{escape(status)}</small><small>{escape(fmt(rec.get("seconds")))} s</small></h3>'
            f'<div class="stage"><div class="tables">{_kv_table(info)}<h4>metrics</h4>{mtable}</div>'
            f'<div>{pic}</div></div></section>')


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


# -- page -----------------------------------------------------------------------------------------
def render_html(run_dir: Path, manifest: dict, figures: list[StageFigure]) -> str:
    """The page's HTML for ``manifest`` of the run folder ``run_dir``, with the stage ``figures``."""
    run = manifest.get("run", run_dir.name)
    stages = manifest.get("stages", {})
    pics = result_pictures(run_dir, manifest)
    headline, pictures = _headline_section(manifest), _pictures_section(manifest, pics)
    figures_html = _figures_section(run_dir, manifest, figures, pics.files)
    nav = ['<a href="#result">result</a>'] + (['<a href="#figures">figures</a>'] if figures_html else [])
    nav += ['<a href="#summary">run</a>', '<a href="#stages">stages</a>', '<a href="#files">files</a>']
    ran = sum(r.get("status") == "ran" for r in stages.values())
    status = f"{len(stages)} stages: {ran} ran, {len(stages) - ran} cached" if stages else "no stages"
    stage_html = "\n".join(_stage_section(run_dir, n, r) for n, r in stages.items())
    result = (f'<section id="result"><h2>Result</h2>{headline}{pictures}'
              f'{"" if headline or pictures else "<p>this run has no results yet</p>"}</section>')
    body = "\n".join([
        f"<header><div><h1>devfab run: {escape(run)}</h1><p>{escape(manifest.get('config', {}).get('input', ''))}"
        f"</p></div><div class=\"run-status\">{escape(status)}</div></header>",
        f"<nav>{' '.join(nav)}</nav>", "<main>", result, figures_html,
        _summary_section(manifest), _overview_table(manifest),
        f'<section id="stage-details"><h2>Stage details</h2>{stage_html}</section>' if stages else "",
        _files_section(run_dir, manifest), "</main>"])
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>devfab run {escape(run)}</title>"
            f"<style>{CSS}{RUN_CSS}</style></head>\n<body>\n{body}\n<script>{SCRIPT}</script>\n</body></html>\n")


def write_run_report(run_dir: Path, registry: Mapping | None = None) -> Path:
    """Write ``run_dir/index.html`` from ``run_dir/manifest.json``, with each stage's figures drawn
    into ``run_dir/report/<stage>/`` by the ``figures`` of the stages in ``registry`` (default: the
    discovered stages). Returns the path of ``index.html``."""
    run_dir = Path(run_dir)
    manifest_path = run_dir / "manifest.json"
    if not manifest_path.is_file():
        raise FileNotFoundError(f"{run_dir}: no manifest.json; is this a devfab run directory?")
    manifest = json.loads(manifest_path.read_text())
    if registry is None:
        from pipeline.engine import discover_stages

        registry = discover_stages()
    page = render_html(run_dir, manifest, stage_figures(run_dir, manifest, registry))
    target = run_dir / "index.html"
    atomic_write(target, lambda tmp: tmp.write_text(page, encoding="utf-8"))
    return target
