"""sheets: DXF (plus SVG, PDF, PNG) cut sheets for cutting plotters and laser cutters.

The flattened pieces are scaled to real size in millimetres (``scale.fit`` mm along an axis of the 3-D
model, or ``scale.factor`` mm per uv unit). Each glued seam gets an ID printed on both partners; each
straight run of a seam gets a tapered glue tab on one side, unioned with that piece's outline (tabs are
shrunk, moved to the partner or dropped when they would overlap their piece or another tab), and the
joint becomes a mountain score line. A run whose two copies coincide in the plane (a slit the flatten
stage left zero-wide) is already joined: it gets neither tab nor ID. Fold edges bending more than
``score_tolerance_deg`` become score lines (SCORE_MOUNTAIN for dihedral > 0, SCORE_VALLEY otherwise).
Outlines are offset by ``kerf``/2 when set. The cut outlines are nested onto sheets (true-shape
bottom-left placer, validated with shapely; a shelf placer is the fallback). The pieces, tabs and
contours, labels, splits, nesting and drawings are built in :mod:`pipeline.fabrication` (``pieces``,
``outlines``, ``labels``, ``split``, ``nesting``, ``drawing``).

Files in the stage folder: ``sheets/sheet-NN.dxf`` (R2000, mm; layers CUT red, SCORE_MOUNTAIN /
SCORE_VALLEY blue with distinct linetypes, LABEL green single-stroke Hershey text, SHEET non-plotting
border), ``sheets/sheet-NN.svg``, ``sheets/sheet-NN.png``, ``sheets.pdf`` (every sheet at real size and
an assembly page), ``assembly.png`` (that page's picture: pieces numbered on the model) and
``sheets.json`` (scale, sheet size, piece → sheet placements, seams with their placed end points,
labels). ``dxf_version: R12`` writes R12 files, which cannot store units (a TEXT on the NOTES layer
says the drawing is in millimetres).

Artifact: a MeshArtifact of the pieces as placed (V = (x, y, 0) in mm, sheet s shifted right by
s × (sheet width + 20 mm)), face fields ``piece`` and ``sheet``; arrays ``poly_points`` / ``poly_offsets``
/ ``poly_layer`` (index into ``LAYER_NAMES``) / ``poly_sheet`` / ``poly_closed`` of every drawn polyline
and ``sheet_size``. Metrics: sheets, utilisation (piece + tab area / area of the sheets used),
utilisation_min_full (lowest over all but the last sheet), pieces, seams, tabs, tabs_dropped,
closed_slits (glued runs whose two copies already coincide in the plane: no tab, no ID, not cut),
cut_length_mm, score_length_mm, mm_per_unit, pieces_not_simple (flattened outlines that touch or overlap
themselves: cut as their cleaned union, slits left uncut), labels_outside (labels that did not fit inside
their piece even at the smallest size), scale_shrink (mm_per_unit / the requested one: < 1 when
``oversize: shrink`` had to scale the model down so every piece fits a sheet), oversize_pieces (pieces
on a sheet of their own size), pieces_split (``oversize: split``, the default: splits of pieces too large
for the sheet along a line across their long axis, preferring fold lines; each split adds a glued seam
with its tabs and IDs), fallback_layout, cut_area_mismatch.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from pipeline.artifacts import ArtifactSchema, MeshArtifact, array, face
from pipeline.config import StageConfig

NAME = "sheets"
DESCRIPTION = "DXF/SVG/PDF cut sheets: real size, glue tabs, edge IDs, score lines, nesting"
INPUTS = ("flatten",)

ARTIFACT = ArtifactSchema(
    face_fields=(face("piece", "int64", (), "piece of each face"), face("sheet", "int64", (), "sheet it is placed on")),
    arrays=(
        array("poly_points", "float64", ("pp", 2), "points of every drawn polyline (mm)"),
        array("poly_offsets", "int64", ("pl+1",), "polyline i is poly_points[off[i]:off[i+1]]"),
        array("poly_layer", "int64", ("pl",), "index into LAYER_NAMES"),
        array("poly_sheet", "int64", ("pl",), "sheet of the polyline"),
        array("poly_closed", "bool", ("pl",), "the polyline is closed"),
        array("sheet_size", "float64", ("ns", 2), "width and height of each sheet (mm)"),
    ),
    metrics={"sheets": "sheets", "utilisation": "piece and tab area over the area of the sheets used",
             "pieces": "pieces"})
LAYER_NAMES = ("SHEET", "CUT", "SCORE_MOUNTAIN", "SCORE_VALLEY", "LABEL")


class Scale(StageConfig):
    fit: float | None = Field(200.0, gt=0, description="the model's extent along `axis` becomes this many mm")
    axis: Literal["longest", "x", "y", "z"] = "longest"
    factor: float | None = Field(None, gt=0, description="mm per flattened (uv) unit; overrides fit")

    @model_validator(mode="after")
    def _one(self):
        if self.fit is None and self.factor is None:
            raise ValueError("set scale.fit or scale.factor")
        return self


class Config(StageConfig):
    scale: Scale = Scale()
    sheet: Literal["A4", "A3", "Letter", "Legal", "mat12x12", "mat12x24", "custom"] = "A4"
    sheet_width: float | None = Field(None, gt=0, description="mm, for sheet: custom")
    sheet_height: float | None = Field(None, gt=0, description="mm, for sheet: custom")
    landscape: bool = False
    margin: float = Field(10.0, ge=0, description="mm kept free along every sheet edge")
    gap: float = Field(3.0, ge=0, description="mm between parts (at least the kerf)")
    kerf: float = Field(0.0, ge=0, description="laser kerf in mm: outlines are offset outwards by kerf/2")
    rotation: bool = Field(True, description="let the nester rotate parts")
    rotations: int = Field(8, ge=1, le=36, description="with rotation: try this many equal turns (from 0 and "
                           "from the part's minimum bounding box angle)")
    tabs: bool = Field(True, description="glue tabs on one side of every glued run; false: edge to edge")
    tab_height: float = Field(6.0, gt=0, description="mm")
    tab_taper_deg: float = Field(45.0, gt=5, lt=90)
    tab_flatness: float = Field(1.0, gt=0, description="mm: a seam is split into runs that stay this close to "
                                "their chord, one tab per run")
    score_tolerance_deg: float = Field(5.0, ge=0, description="fold edges bending less are not scored (paper "
                                       "follows gentler bends by itself)")
    dashed_folds: bool = Field(False, description="physically dashed score lines (for blade cutters)")
    dash: float = Field(3.0, gt=0)
    dash_gap: float = Field(2.0, gt=0)
    labels: bool = True
    label_height: float = Field(4.0, gt=0, description="mm cap height of piece numbers (edge IDs: 3/4 of it)")
    dxf_version: Literal["R2000", "R12"] = "R2000"
    sheet_border: bool = Field(True, description="draw the sheet outline (layer SHEET, not plotted in DXF "
                               "R2000; turn off for cutter software that ignores the plot flag)")
    oversize: Literal["split", "shrink", "error", "own_sheet"] = Field(
        "split", description="a piece (with its tabs) larger than the usable sheet: split it along a line across "
        "its long axis that follows fold lines where it can (a new glued seam; a piece that cannot be split gets "
        "a sheet of its own), shrink the whole model until it fits (metric scale_shrink < 1), fail with a "
        "message, or give it a sheet of its own size")

    @model_validator(mode="after")
    def _check(self):
        if self.gap < self.kerf:
            raise ValueError(f"gap ({self.gap} mm) must be at least the kerf ({self.kerf} mm)")
        if self.sheet == "custom" and (self.sheet_width is None or self.sheet_height is None):
            raise ValueError("sheet: custom needs sheet_width and sheet_height (mm)")
        return self

    def sheet_size(self) -> tuple[float, float]:
        from pipeline.fabrication.nesting import SHEET_PRESETS_MM

        w, h = (self.sheet_width, self.sheet_height) if self.sheet == "custom" else SHEET_PRESETS_MM[self.sheet]
        return (max(w, h), min(w, h)) if self.landscape else (w, h)


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    from pipeline.errors import ConfigError
    from pipeline.fabrication import nesting
    from pipeline.fabrication.drawing import (draw_sheets, label_records, placed_vertices, polyline_length,
                                              polyline_table, seam_records)
    from pipeline.fabrication.dxf import write_dxf
    from pipeline.fabrication.labels import piece_and_seam_labels
    from pipeline.fabrication.outlines import OutlineSettings, piece_outlines
    from pipeline.fabrication.pieces import extract_pieces, scale_factor
    from pipeline.fabrication.render import assembly_png, sheet_png, write_pdf
    from pipeline.fabrication.split import split_oversize
    from pipeline.fabrication.svg import write_svg

    # real size: mm per uv unit; pieces too large for a sheet are split (oversize: split)
    art = inputs["flatten"]
    W, H = config.sheet_size()
    usable = (W - 2 * config.margin, H - 2 * config.margin)
    k = k_requested = scale_factor(art, config.scale.fit, config.scale.axis, config.scale.factor)
    splits = 0
    if config.oversize == "split":
        art, splits = split_oversize(art, k, usable, config.tab_height + config.gap + 2 * config.kerf,
                                     np.radians(config.score_tolerance_deg), config.rotation, config.rotations)

    # pieces and seams, outlines with glue tabs (oversize: shrink — scale down until the largest piece fits)
    tab_settings = OutlineSettings(tabs=config.tabs, tab_height=config.tab_height, tab_taper_deg=config.tab_taper_deg,
                                   tab_flatness=config.tab_flatness, kerf=config.kerf)
    for _ in range(5):
        pieces, seams = extract_pieces(art, k, config.score_tolerance_deg)
        with context.progress(total=len(pieces), desc="tabs and outlines", unit="piece") as bar:
            out = piece_outlines(pieces, seams, tab_settings, progress=bar.update)
        need = min(nesting.fit_ratio(g, usable, config.rotation, config.rotations) for g in out.footprints)
        if config.oversize != "shrink" or need >= 1.0:
            break
        k *= 0.995 * need
    P = len(pieces)

    # labels: piece numbers and seam IDs, in piece coordinates
    labels = piece_and_seam_labels(pieces, out.polys, out.runs, config.label_height) if config.labels else []

    # nesting (pieces larger than the sheet: error or their own sheet)
    too_big = nesting.oversize_parts(out.footprints, W, H, config.margin, config.gap, config.rotation)
    if too_big and config.oversize == "error":  # (split: a piece no line could divide cleanly gets its own sheet)
        p, size = next(iter(too_big.items()))
        raise ConfigError(f"sheets: piece P{p + 1} ({size[0]:.0f} × {size[1]:.0f} mm at this scale) "
                          f"does not fit the usable {usable[0]:.0f} × {usable[1]:.0f} mm of a {config.sheet} "
                          "sheet; choose a larger `sheet`, a smaller `scale.fit`, `oversize: shrink` or "
                          "`oversize: own_sheet`")
    with context.progress(total=P - len(too_big), desc="nesting", unit="piece") as bar:
        place, sizes, fallback = nesting.sheet_layout(out.footprints, too_big, W, H, config.margin, config.gap,
                                                      config.rotation, config.rotations, progress=bar.update)
    n_sheets = len(sizes)

    # drawings
    drawings = draw_sheets(sizes, place, pieces, out.cut_polys, out.runs, labels, border=config.sheet_border,
                           dash=(config.dash, config.dash_gap) if config.dashed_folds else None)

    # files
    workdir = Path(context.workdir)
    (workdir / "sheets").mkdir(parents=True, exist_ok=True)
    titles = []
    with context.progress(total=n_sheets, desc="writing", unit="sheet") as bar:
        for s, d in enumerate(drawings):
            stem = workdir / "sheets" / f"sheet-{s + 1:02d}"
            write_dxf(d, stem.with_suffix(".dxf"), config.dxf_version)
            write_svg(d, stem.with_suffix(".svg"))
            titles.append(f"sheet {s + 1}/{n_sheets} ({d.width:.0f} × {d.height:.0f} mm)")
            sheet_png(d, stem.with_suffix(".png"), titles[-1])
            bar.update()
    piece_face = np.asarray(art.face_fields["piece"])
    write_pdf(drawings, workdir / "sheets.pdf", art.V, art.F, piece_face, titles)
    assembly_png(workdir / "assembly.png", art.V, art.F, piece_face)

    # metrics and sheets.json
    piece_area = [sum(g.area for g in out.cut_polys[p]) for p in range(P)]
    sheet_area = [w * h for w, h in sizes]
    used = [sum(piece_area[p] for p in range(P) if place[p].sheet == s) / sheet_area[s] for s in range(n_sheets)]
    full = [u for s, u in enumerate(used[:-1]) if sizes[s] == (W, H)]
    runs, tabs = out.runs, out.tabs
    metrics = {
        "sheets": n_sheets, "utilisation": sum(piece_area) / sum(sheet_area),
        "utilisation_min_full": min(full) if full else float("nan"),
        "pieces": P, "seams": len(seams), "tabs": sum(len(t) for t in tabs),
        "tabs_dropped": sum(r["tab_side"] is None and not r["closed"] for r in runs) if config.tabs else 0,
        "closed_slits": sum(r["closed"] for r in runs),
        "cut_length_mm": sum(polyline_length(c, True) for d in drawings for c in d.cut),
        "score_length_mm": sum(polyline_length(c, False) for d in drawings for c in d.mountain + d.valley),
        "mm_per_unit": k, "pieces_not_simple": out.self_overlap,
        "labels_outside": sum(not lab.inside for lab in labels),
        "scale_shrink": k / k_requested, "oversize_pieces": len(too_big), "pieces_split": splits,
        "fallback_layout": fallback, "cut_area_mismatch": out.area_mismatch,
    }
    sheets_json = {
        "units": "mm", "mm_per_unit": k, "mm_per_unit_requested": k_requested, "sheet": config.sheet,
        "sheet_sizes": [list(s) for s in sizes],
        "margin": config.margin, "gap": config.gap, "kerf": config.kerf, "dxf_version": config.dxf_version,
        "files": [f"sheets/sheet-{s + 1:02d}.{ext}" for s in range(n_sheets) for ext in ("dxf", "svg", "png")]
        + ["sheets.pdf", "assembly.png"],
        "pieces": [{"piece": p + 1, "sheet": place[p].sheet + 1, "angle_rad": round(place[p].angle, 12),
                    "offset_mm": [round(place[p].dx, 6), round(place[p].dy, 6)],
                    "area_mm2": round(piece_area[p], 4), "tabs": len(tabs[p]),
                    "tab_area_mm2": round(sum(t.area for t in tabs[p]), 6), "outline_simple": bool(out.valid[p])}
                   for p in range(P)],
        "seams": seam_records(runs, pieces, place), "labels": label_records(labels, place),
        "utilisation_per_sheet": [round(u, 6) for u in used],
    }
    (workdir / "sheets.json").write_text(json.dumps(sheets_json, indent=1, sort_keys=True) + "\n")

    XY = placed_vertices(np.asarray(art.vertex_fields["uv"]) * k, np.asarray(art.F), piece_face,
                         art.arrays["boundary_edges"], art.arrays["loop_offsets"], place, sizes)
    arrays = {**polyline_table(drawings, LAYER_NAMES), "sheet_size": np.asarray(sizes, np.float64)}
    sheet_face = np.array([place[p].sheet for p in piece_face], dtype=np.int64) if len(piece_face) else piece_face
    return MeshArtifact(V=XY, F=np.asarray(art.F), face_fields={"piece": piece_face, "sheet": sheet_face},
                        arrays=arrays, metrics=metrics, info={"layers": list(LAYER_NAMES)})


def preview(artifact: MeshArtifact, path: Path) -> None:
    """All sheets side by side, drawn from the artifact's polylines."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from pipeline.fabrication.drawing import LAYERS, SHEET_SPACING_MM

    a = artifact.arrays
    sizes = a["sheet_size"]
    shifts = np.cumsum([0.0] + [w + SHEET_SPACING_MM for w, _ in sizes])
    total_w, max_h = shifts[-1], sizes[:, 1].max() if len(sizes) else 1.0
    fig = plt.figure(figsize=(min(16, max(4, 8 * total_w / max_h)), 8.6))
    ax = fig.add_axes([0, 0, 1, 0.94])
    for li, name in enumerate(LAYER_NAMES):
        segs = []
        for i in np.flatnonzero(a["poly_layer"] == li):
            pl = a["poly_points"][a["poly_offsets"][i]:a["poly_offsets"][i + 1]] + [shifts[a["poly_sheet"][i]], 0]
            segs.append(np.vstack([pl, pl[:1]]) if a["poly_closed"][i] else pl)
        ax.add_collection(LineCollection(segs, colors=LAYERS[name][1], linewidths=0.5))
    ax.set_xlim(-5, total_w - 15)
    ax.set_ylim(-5, max_h + 5)
    ax.set_aspect("equal")
    ax.set_axis_off()
    m = artifact.metrics
    fig.suptitle(f"sheets: {int(m['sheets'])} sheet(s), {int(m['pieces'])} pieces, {int(m['tabs'])} tabs, "
                 f"utilisation {100 * m['utilisation']:.0f} %", fontsize=10)
    fig.savefig(path, dpi=90, metadata={"Software": None})
    plt.close(fig)
