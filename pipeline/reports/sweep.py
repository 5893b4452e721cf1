"""Sweep summary files: ``sweep.json`` (everything), ``sweep.csv`` (one row per variant) and
``sweep.html`` (the same rows, sortable, with preview thumbnails linking to each variant's report).

The reuse figures answer "what did sharing upstream stages save": *from scratch* is the sum over
variants of every stage's compute time (what one-by-one runs on an empty cache would cost), *unique*
is the sum over distinct stage keys (what the sweep computes at most once each).
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

from pipeline.reports.html import (CSS, SCRIPT, atomic_write, escape, fmt, href, new_figure, save_figure,
                                   sort_value)

# (column label, stage, metric name) of the key metrics shown for every variant, when present
KEY_METRICS = (
    ("DAF", "develop", "daf"),
    ("Hausdorff / diag", "develop", "hausdorff_over_diag"),
    ("seam vertices", "cut", "seam_vertices"),
    ("seam length / diag", "cut", "cut_length_over_diag"),
    ("pieces", "flatten", "pieces"),
    ("overlap", "flatten", "overlap_area_fraction"),
    ("stretch p95", "flatten", "stretch_p95"),
    ("stretch max", "flatten", "stretch_max"),
    ("area distortion max", "flatten", "area_distortion_max"),
    ("sheets", "sheets", "sheets"),
    ("utilisation", "sheets", "utilisation"),
)
THUMB_STAGES = ("cut", "flatten", "develop", "coarsen")
PLOT_PNG = "sweep.png"
PLOT_METRICS = ("seam length / diag", "pieces", "stretch p95", "stretch max", "area distortion max", "sheets",
                "utilisation", "DAF", "Hausdorff / diag")


def variant_metrics(manifest: dict | None) -> dict[str, Any]:
    """Key metrics of one published variant, plus its from-scratch compute seconds."""
    if not manifest:
        return {}
    stages = manifest.get("stages", {})
    out = {label: stages[stage]["metrics"].get(metric) for label, stage, metric in KEY_METRICS if stage in stages}
    out["compute seconds"] = round(sum(float(r.get("compute_seconds") or 0) for r in stages.values()), 3)
    return out


def reuse_totals(outcome) -> dict[str, Any]:
    """Task counts and the compute time that sharing identical stages saved (see module docstring)."""
    unique: dict[str, float] = {}
    scratch = 0.0
    for v in outcome.variants:
        for rec in (v.manifest or {}).get("stages", {}).values():
            seconds = float(rec.get("compute_seconds") or 0)
            scratch += seconds
            unique[rec["key"]] = seconds
    statuses = [t["status"] for t in outcome.tasks.values()]
    unique_seconds = sum(unique.values())
    return {"variants": len(outcome.variants),
            "variants_ok": sum(v.status in ("ok", "resumed") for v in outcome.variants),
            "variants_failed": sum(v.status == "failed" for v in outcome.variants),
            "variants_resumed": sum(v.status == "resumed" for v in outcome.variants),
            "tasks": len(statuses), "tasks_ran": statuses.count("ran"), "tasks_cached": statuses.count("cached"),
            "tasks_failed": statuses.count("failed"), "tasks_resumed": statuses.count("resumed"),
            "wall_seconds": outcome.seconds, "compute_seconds_from_scratch": round(scratch, 3),
            "compute_seconds_unique": round(unique_seconds, 3),
            "compute_seconds_saved_by_reuse": round(scratch - unique_seconds, 3)}


def _rows(outcome) -> tuple[list[str], list[dict[str, Any]]]:
    override_keys: list[str] = []
    for v in outcome.variants:
        for k, _ in v.overrides:
            if k not in override_keys:
                override_keys.append(k)
    metric_cols: list[str] = []
    rows = []
    for v in outcome.variants:
        m = variant_metrics(v.manifest)
        for k in m:
            if k not in metric_cols:
                metric_cols.append(k)
        inp = (v.manifest or {}).get("config", {}).get("input")
        row = {"variant": v.name, "status": v.status, "input": Path(inp).name if inp else "",
               **{k: dict(v.overrides).get(k) for k in override_keys}, **m,
               "failed stage": v.failed_stage or "", "error": v.error or ""}
        rows.append(row)
    order = ["variant", "status", "input"] + override_keys + metric_cols + ["failed stage", "error"]
    return order, rows


def plot_tradeoff(outcome, path: Path) -> bool:
    """Small multiples of the key metrics against the swept value (Figure 7.17's trade-off), drawn
    when the sweep varies exactly one numeric setting (one line per input mesh). Returns whether a
    plot was written."""
    keys = {k for v in outcome.variants for k, _ in v.overrides}
    if len(keys) != 1:
        return False
    key = keys.pop()
    ok = [v for v in outcome.variants if v.manifest]
    if len(ok) < 2 or not all(isinstance(dict(v.overrides)[key], (int, float)) for v in ok):
        return False
    series: dict[str, list[tuple[float, dict]]] = {}
    for v in ok:
        inp = Path(v.manifest.get("config", {}).get("input", "")).name
        series.setdefault(inp, []).append((float(dict(v.overrides)[key]), variant_metrics(v.manifest)))
    def varies(m: str) -> bool:   # metrics the swept value does not change (shared stages) are left out
        vals = {round(float(r[m]), 12) for pts in series.values() for _, r in pts if isinstance(r.get(m), (int, float))}
        return len(vals) > 1

    metrics = [m for m in PLOT_METRICS if varies(m)]
    if not metrics:
        return False
    from matplotlib.ticker import NullFormatter

    cols = min(3, len(metrics))
    rows = -(-len(metrics) // cols)
    fig = new_figure((4.0 * cols, 2.8 * rows))
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    xs_all = [x for pts in series.values() for x, _ in pts]
    log_x = min(xs_all) > 0 and max(xs_all) / min(xs_all) >= 4
    for ax, m in zip(axes, metrics):
        for inp, pts in sorted(series.items()):
            pts = sorted((x, r[m]) for x, r in pts if isinstance(r.get(m), (int, float)))
            if pts:
                ax.plot([x for x, _ in pts], [y for _, y in pts], "o-", lw=1.2, ms=4, label=inp)
        ax.set_title(m, fontsize=10)
        ax.set_xlabel(key, fontsize=8)
        if log_x:
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
        ticks = sorted(set(xs_all))
        ax.set_xticks(ticks)
        ax.set_xticklabels([f"{t:g}" for t in ticks])
        ax.grid(True, color="0.9")
        ax.tick_params(labelsize=8)
    for ax in axes[len(metrics):]:
        ax.set_visible(False)
    if len(series) > 1:
        axes[0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
    return True


def _csv_value(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, (list, dict)):
        return json.dumps(v)
    return str(v)


def sweep_csv(outcome) -> str:
    cols, rows = _rows(outcome)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_csv_value(r.get(c)) for c in cols])
    return buf.getvalue()


def _thumbs(sweep_dir: Path, v) -> str:
    if not v.manifest:
        return ""
    rel_run = Path(v.run_dir).relative_to(sweep_dir).as_posix()
    pics = []
    for stage in THUMB_STAGES:
        rec = v.manifest["stages"].get(stage)
        if rec and rec.get("preview") and (Path(v.run_dir) / rec["preview"]).is_file():
            rel = f"{rel_run}/{rec['preview']}"
            pics.append(f'<a href="{href(rel)}"><img src="{href(rel)}" alt="{escape(v.name)} {stage}" '
                        f'title="{escape(stage)}" loading="eager"></a>')
        if len(pics) == 2:
            break
    return "".join(pics)


def sweep_html(spec, outcome, totals: dict, plot: bool = False) -> str:
    cols, rows = _rows(outcome)
    sweep_dir = outcome.sweep_dir
    head = "".join(f"<th>{escape(c)}</th>" for c in cols) + "<th>previews</th>"
    body = []
    for v, r in zip(outcome.variants, rows):
        cells = []
        for c in cols:
            val = r.get(c)
            if c == "variant" and v.manifest and (Path(v.run_dir) / "index.html").is_file():
                rel = (Path(v.run_dir) / "index.html").relative_to(sweep_dir).as_posix()
                cells.append(f'<td><a href="{href(rel)}">{escape(val)}</a></td>')
            elif isinstance(val, (int, float)) and not isinstance(val, bool):
                cells.append(f'<td class="num" data-sort="{sort_value(val)}">{escape(fmt(val))}</td>')
            else:
                cls = f' class="status-{escape(val)}"' if c == "status" else ""
                cells.append(f"<td{cls}>{escape(fmt(val) if val not in (None, '') else '')}</td>")
        body.append(f"<tr>{''.join(cells)}<td class=\"thumbs\">{_thumbs(sweep_dir, v)}</td></tr>")
    summary = "".join(f"<tr><th>{escape(k.replace('_', ' '))}</th><td>{escape(fmt(v))}</td></tr>" for k, v in totals.items())
    task_rows = "".join(
        f"<tr><td>{escape(t['stage'])}</td><td><code title=\"{escape(k)}\">{escape(k[:12])}</code></td>"
        f"<td class=\"status-{escape(t['status'])}\">{escape(t['status'])}</td>"
        f"<td class=\"num\" data-sort=\"{sort_value(len(t['variants']))}\">{len(t['variants'])}</td>"
        f"<td>{escape(t.get('error') or '')}</td></tr>" for k, t in outcome.tasks.items())
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        f"<title>devfab sweep {escape(spec.name)}</title><style>{CSS}"
        ".thumbs img{height:110px;margin-right:4px}</style></head>\n<body>\n"
        f"<header><h1>devfab sweep: {escape(spec.name)}</h1><p>{escape(spec.source)} · {len(outcome.variants)} variants"
        "</p></header>\n<main>\n"
        f"<section id=\"summary\"><h2>Summary</h2><table class=\"kv\"><tbody>{summary}</tbody></table>"
        "<p><a href=\"sweep.csv\">sweep.csv</a> · <a href=\"sweep.json\">sweep.json</a></p></section>\n"
        + (f'<section id="tradeoff"><h2>Trade-off</h2><img class="plot" src="{PLOT_PNG}" alt="key metrics '
           'against the swept value"></section>\n' if plot else "") +
        f"<section id=\"variants\"><h2>Variants</h2><p>Click a column to sort; a variant's name opens its run "
        f"report.</p><table class=\"sortable\" id=\"variant-table\"><thead><tr>{head}</tr></thead>"
        f"<tbody>{''.join(body)}</tbody></table></section>\n"
        "<section id=\"tasks\"><h2>Stage tasks</h2><p>One task per distinct stage key; <em>variants</em> is how "
        "many variants share it.</p><table class=\"sortable\"><thead><tr><th>stage</th><th>key</th><th>status</th>"
        f"<th>variants</th><th>error</th></tr></thead><tbody>{task_rows}</tbody></table></section>\n"
        f"</main>\n<script>{SCRIPT}</script>\n</body></html>\n")


def write_sweep_summary(spec, plan, outcome) -> dict:
    """Write sweep.json, sweep.csv and sweep.html into the sweep folder; returns the totals."""
    totals = reuse_totals(outcome)
    data = {"sweep": spec.name, "source": spec.source, "stages": list(plan.stage_names), "totals": totals,
            "variants": [{"name": v.name, "status": v.status, "overrides": dict(v.overrides),
                          "keys": dict(plan.keys[v.name]), "run_dir": v.run_dir, "failed_stage": v.failed_stage,
                          "error": v.error, "metrics": variant_metrics(v.manifest)} for v in outcome.variants],
            "tasks": outcome.tasks}
    d = outcome.sweep_dir
    plot = plot_tradeoff(outcome, d / PLOT_PNG)
    if not plot:
        (d / PLOT_PNG).unlink(missing_ok=True)
    atomic_write(d / "sweep.json", lambda p: p.write_text(json.dumps(data, indent=2, default=str) + "\n"))
    atomic_write(d / "sweep.csv", lambda p: p.write_text(sweep_csv(outcome)))
    atomic_write(d / "sweep.html", lambda p: p.write_text(sweep_html(spec, outcome, totals, plot)))
    return totals
