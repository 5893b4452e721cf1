"""sheets: DXF (plus SVG, PDF, PNG) cut sheets for cutting plotters and laser cutters.

The flattened pieces are scaled to real size in millimetres (``scale.fit`` mm along an axis of the 3-D
model, or ``scale.factor`` mm per uv unit). Each glued seam gets an ID printed on both partners; each
straight run of a seam gets a tapered glue tab on one side, unioned with that piece's outline (tabs are
shrunk, moved to the partner or dropped when they would overlap their piece or another tab), and the
joint becomes a tab fold line (layer TAB_FOLD). A run whose two copies coincide in the plane (a slit the
flatten stage left zero-wide) is already joined: it gets neither tab nor ID, and is scored where it
bends. Scores only where the material is folded: an interior edge is scored when it is a crease, its
|dihedral| above ``crease_deg`` (default 20°; SCORE_MOUNTAIN for dihedral > 0, SCORE_VALLEY otherwise);
edges that bend less are smooth bending and get no line (``bend_guides: true`` draws faint guides along
the rulings there instead, layer BEND_GUIDE, never cut). Outlines are offset by ``kerf``/2 when set. The
cut outlines are nested onto sheets (``nesting.method``: sparrow's strip packing cut into sheets and
topped up by the true-shape bottom-left placer, or that placer alone, or shelves; every layout validated
with shapely, the next nester used when one fails). Plotter conventions: CUT contours are closed and
come last in every file, inner contours before the contour holding them; ``registration_marks: true``
adds print-and-cut marks in the sheet corners (layer REGISTRATION). The pieces, tabs and contours,
labels, splits, guides, nesting and drawings are built in :mod:`pipeline.fabrication` (``pieces``,
``outlines``, ``labels``, ``split``, ``guides``, ``nesting``, ``sparrow``, ``drawing``).

Files in the stage folder: ``sheets/sheet-NN.dxf`` (R2000, mm; layers CUT red, SCORE_MOUNTAIN /
SCORE_VALLEY / TAB_FOLD blue with distinct linetypes, LABEL green single-stroke Hershey text, SHEET and
BEND_GUIDE non-plotting, REGISTRATION black filled), ``sheets/sheet-NN.svg``, ``sheets/sheet-NN.png``,
``sheets.pdf`` (every sheet at real size and an assembly page), ``assembly.png`` (that page's picture:
pieces numbered on the model) and ``sheets.json`` (scale, sheet size, piece → sheet placements, seams
with their placed end points, labels, the nester used). ``dxf_version: R12`` writes R12 files, which
cannot store units (a TEXT on the NOTES layer says the drawing is in millimetres).

Artifact: a MeshArtifact of the pieces as placed (V = (x, y, 0) in mm, sheet s shifted right by
s × (sheet width + 20 mm)), face fields ``piece`` and ``sheet``; arrays ``poly_points`` / ``poly_offsets``
/ ``poly_layer`` (index into ``LAYER_NAMES``) / ``poly_sheet`` / ``poly_closed`` of every drawn polyline
and ``sheet_size``. Metrics: sheets, utilisation (piece + tab area / area of the sheets used),
utilisation_min_full (lowest over all but the last sheet), pieces, seams, tabs, tabs_dropped,
closed_slits (glued runs whose two copies already coincide in the plane: no tab, no ID, not cut),
cut_length_mm, score_length_mm (creases and joined seams), tab_fold_length_mm, score_over_cut
(score_length_mm / cut_length_mm), bend_guides, mm_per_unit, pieces_not_simple (flattened outlines that
touch or overlap themselves: cut as their cleaned union, slits left uncut), pieces_overlapping_themselves
(those of them that cross or cover themselves rather than only touch at points), labels_outside (labels that
did not fit inside their piece even at the smallest size), scale_shrink (mm_per_unit / the requested
one: < 1 when ``oversize: shrink`` had to scale the model down so every piece fits a sheet),
oversize_pieces (pieces on a sheet of their own size), pieces_split (``oversize: split``, the default:
splits of pieces too large for the sheet along a line across their long axis, preferring creases; each
split adds a glued seam with its tabs and IDs), fallback_layout (1 when another nester than
``nesting.method`` made the layout), nesting_sparrow_sheets (sheets whose sparrow page was kept),
nesting_time_capped (sparrow solves stopped by the time cap: then the layout may differ between
machines), cut_area_mismatch.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import AliasChoices, Field, model_validator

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
LAYER_NAMES = ("SHEET", "CUT", "SCORE_MOUNTAIN", "SCORE_VALLEY", "LABEL", "TAB_FOLD", "BEND_GUIDE", "REGISTRATION")


class Scale(StageConfig):
    fit: float | None = Field(200.0, gt=0, description="the model's extent along `axis` becomes this many mm")
    axis: Literal["longest", "x", "y", "z"] = "longest"
    factor: float | None = Field(None, gt=0, description="mm per flattened (uv) unit; overrides fit")

    @model_validator(mode="after")
    def _one(self):
        if self.fit is None and self.factor is None:
            raise ValueError("set scale.fit or scale.factor")
        return self


class Nesting(StageConfig):
    method: Literal["spyrrow", "bottom_left", "shelf"] = Field(
        "spyrrow", description="spyrrow: sparrow's strip packing cut into sheets, topped up by the bottom-left "
        "placer (falls back to bottom_left when spyrrow is missing or fails); bottom_left: the true-shape "
        "bottom-left placer alone; shelf: bounding boxes in rows")
    evaluations: int = Field(300_000, gt=0, description="sparrow's budget of candidate placements per strip "
                             "solve: with the fixed seed, the same layout on any machine")
    seconds: int = Field(60, ge=1, description="time cap per sparrow solve; a solve it stops (metric "
                         "nesting_time_capped) may differ between machines")
    seed: int = Field(0, ge=0, description="sparrow's random seed")
    free_rotation: bool = Field(True, description="with rotation: sparrow may turn the parts by any angle; "
                                "false: only by the `rotations` turns the bottom-left placer tries")
    grow_solves: int = Field(4, ge=0, description="spyrrow: at most this many more sparrow runs per sheet put "
                             "parts straddling the strip's cut back on the sheet when they fit (0: none)")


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
    crease_deg: float = Field(20.0, ge=0, validation_alias=AliasChoices("crease_deg", "score_tolerance_deg"),
                              description="interior edges whose |dihedral| exceeds this are creases and get a score "
                              "line; gentler bends are smooth bending, rolled not folded (old name: "
                              "score_tolerance_deg)")
    bend_guides: bool = Field(False, description="faint guides along the rulings where a piece bends smoothly "
                              "(layer BEND_GUIDE, never cut, not plotted in DXF; off by default because SVG has "
                              "no plot flag and a cutter would draw or cut them)")
    bend_guide_spacing: float = Field(12.0, gt=0, description="mm between bend guides")
    registration_marks: bool = Field(False, description="print-and-cut registration marks at the sheet corners "
                                     "(layer REGISTRATION, printed solid: a square top left, L corners top right "
                                     "and bottom left, in the sheet margin)")
    registration_inset: float = Field(4.0, ge=0, description="mm from the sheet edges to the marks")
    registration_size: float = Field(5.0, gt=0, description="mm side of the square mark (L legs 20 mm, 0.5 mm thick)")
    nesting: Nesting = Nesting()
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
        if self.registration_marks and self.registration_inset + self.registration_size > self.margin:
            raise ValueError(f"registration marks need margin >= registration_inset + registration_size "
                             f"({self.registration_inset + self.registration_size} mm), margin is {self.margin} mm")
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
    from pipeline.fabrication.guides import bend_guides
    from pipeline.fabrication.labels import piece_and_seam_labels
    from pipeline.fabrication.outlines import OutlineSettings, piece_outlines
    from pipeline.fabrication.pieces import extract_pieces, scale_factor
    from pipeline.fabrication.render import assembly_png, sheet_png, write_pdf
    from pipeline.fabrication.sparrow import SparrowBudget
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
                                     np.radians(config.crease_deg), config.rotation, config.rotations)

    # pieces and seams, outlines with glue tabs (oversize: shrink — scale down until the largest piece fits)
    tab_settings = OutlineSettings(tabs=config.tabs, tab_height=config.tab_height, tab_taper_deg=config.tab_taper_deg,
                                   tab_flatness=config.tab_flatness, kerf=config.kerf)
    for _ in range(5):
        pieces, seams = extract_pieces(art, k, config.crease_deg)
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
    too_big = nesting.oversize_parts(out.footprints, W, H, config.margin, config.gap, config.rotation, config.rotations)
    if too_big and config.oversize == "error":  # (split: a piece no line could divide cleanly gets its own sheet)
        p, size = next(iter(too_big.items()))
        raise ConfigError(f"sheets: piece P{p + 1} ({size[0]:.0f} × {size[1]:.0f} mm at this scale) "
                          f"does not fit the usable {usable[0]:.0f} × {usable[1]:.0f} mm of a {config.sheet} "
                          "sheet; choose a larger `sheet`, a smaller `scale.fit`, `oversize: shrink` or "
                          "`oversize: own_sheet`")
    nest_cfg = config.nesting
    with context.progress(total=P - len(too_big), desc="nesting", unit="piece") as bar:
        place, sizes, nest_info = nesting.nested_layout(
            out.footprints, too_big, W, H, config.margin, config.gap, config.rotation, config.rotations,
            progress=bar.update, method=nest_cfg.method,
            budget=SparrowBudget(nest_cfg.evaluations, nest_cfg.seconds, nest_cfg.seed),
            free_rotation=nest_cfg.free_rotation, grow_solves=nest_cfg.grow_solves)
    n_sheets = len(sizes)

    # drawings
    guides = bend_guides(art, k, pieces, out.polys, np.radians(config.crease_deg),
                         config.bend_guide_spacing) if config.bend_guides else None
    drawings = draw_sheets(sizes, place, pieces, out.cut_polys, out.runs, labels, border=config.sheet_border,
                           dash=(config.dash, config.dash_gap) if config.dashed_folds else None, guides=guides,
                           marks=(config.registration_inset, config.registration_size)
                           if config.registration_marks else None)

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
    cut_mm = sum(polyline_length(c, True) for d in drawings for c in d.cut)
    score_mm = sum(polyline_length(c, False) for d in drawings for c in d.mountain + d.valley)
    tab_fold_mm = sum(polyline_length(c, False) for d in drawings for c in d.tab_fold)
    metrics = {
        "sheets": n_sheets, "utilisation": sum(piece_area) / sum(sheet_area),
        "utilisation_min_full": min(full) if full else float("nan"),
        "pieces": P, "seams": len(seams), "tabs": sum(len(t) for t in tabs),
        "tabs_dropped": sum(r["tab_side"] is None and not r["closed"] for r in runs) if config.tabs else 0,
        "closed_slits": sum(r["closed"] for r in runs), "cut_length_mm": cut_mm,
        "score_length_mm": score_mm, "tab_fold_length_mm": tab_fold_mm, "score_over_cut": score_mm / max(cut_mm, 1e-300),
        "bend_guides": sum(len(d.guide) for d in drawings), "pieces_overlapping_themselves": sum(out.overlapping),
        "mm_per_unit": k, "pieces_not_simple": out.self_overlap, "labels_outside": sum(not lab.inside for lab in labels),
        "scale_shrink": k / k_requested, "oversize_pieces": len(too_big), "pieces_split": splits,
        "fallback_layout": nest_info["fallback"], "nesting_sparrow_sheets": nest_info["sparrow_sheets"],
        "nesting_time_capped": nest_info["capped"], "cut_area_mismatch": out.area_mismatch}
    sheets_json = {
        "units": "mm", "mm_per_unit": k, "mm_per_unit_requested": k_requested, "sheet": config.sheet,
        "sheet_sizes": [list(s) for s in sizes],
        "margin": config.margin, "gap": config.gap, "kerf": config.kerf, "dxf_version": config.dxf_version,
        "files": [f"sheets/sheet-{s + 1:02d}.{ext}" for s in range(n_sheets) for ext in ("dxf", "svg", "png")]
        + ["sheets.pdf", "assembly.png"],
        "pieces": [{"piece": p + 1, "sheet": place[p].sheet + 1, "angle_rad": round(place[p].angle, 12),
                    "offset_mm": [round(place[p].dx, 6), round(place[p].dy, 6)],
                    "area_mm2": round(piece_area[p], 4), "tabs": len(tabs[p]),
                    "tab_area_mm2": round(sum(t.area for t in tabs[p]), 6), "outline_simple": bool(out.valid[p]),
                    "outline_overlaps": bool(out.overlapping[p])}
                   for p in range(P)],
        "seams": seam_records(runs, pieces, place), "labels": label_records(labels, place),
        "utilisation_per_sheet": [round(u, 6) for u in used],
        "nesting": {"method": nest_cfg.method, "nester": nest_info["nester"], "fallback_reason": nest_info["reason"],
                    "sparrow_solves": nest_info["solves"], "sparrow_sheets": nest_info["sparrow_sheets"],
                    "time_capped_solves": nest_info["capped"]}, "layers": list(LAYER_NAMES)}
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
