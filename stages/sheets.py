"""sheets: DXF (plus SVG, PDF, PNG) cut sheets for cutting plotters and laser cutters (issue 6).

The flattened pieces are scaled to real size in millimetres (``scale.fit`` mm along an axis of the 3-D
model, or ``scale.factor`` mm per uv unit). Each glued seam gets an ID printed on both partners; each
straight run of a seam gets a tapered glue tab on one side, unioned with that piece's outline (tabs are
shrunk, moved to the partner or dropped when they would overlap their piece or another tab), and the
joint becomes a mountain score line. A run whose two copies coincide in the plane (a slit the flatten
stage left zero-wide) is already joined: it gets neither tab nor ID. Fold edges bending more than ``score_tolerance_deg`` become score
lines (SCORE_MOUNTAIN for dihedral > 0, SCORE_VALLEY otherwise). Outlines are offset by ``kerf``/2 when
set. The cut outlines are nested onto sheets (true-shape bottom-left placer, validated with shapely;
a shelf placer is the fallback).

Files in the stage folder: ``sheets/sheet-NN.dxf`` (R2000, mm; layers CUT red, SCORE_MOUNTAIN /
SCORE_VALLEY blue with distinct linetypes, LABEL green single-stroke Hershey text, SHEET non-plotting
border), ``sheets/sheet-NN.svg``, ``sheets/sheet-NN.png``, ``sheets.pdf`` (every sheet at real size and
an assembly page), ``assembly.png`` (that page's picture: pieces numbered on the model) and ``sheets.json`` (scale, sheet size, piece → sheet placements, seams with their
placed end points, labels). ``dxf_version: R12`` writes R12 files, which cannot store units (a TEXT
on the NOTES layer says the drawing is in millimetres).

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


def _letters(m: int) -> str:
    """0 -> a, 25 -> z, 26 -> aa, ..."""
    out = ""
    m += 1
    while m:
        m, rem = divmod(m - 1, 26)
        out = chr(97 + rem) + out
    return out


def _readable(angle: float) -> float:
    a = (angle + np.pi) % (2 * np.pi) - np.pi
    return a - np.pi if a > np.pi / 2 else a + np.pi if a < -np.pi / 2 else a


def _label(text, poly, taken, candidates, height, min_height):
    """Strokes of ``text`` at the first candidate (centre(h) -> point, angle) whose box lies inside ``poly``
    and clear of the boxes in ``taken``, trying every candidate at each height from ``height`` down
    to ``min_height``; otherwise at the first candidate, smallest size. Returns (strokes, fitted)."""
    from shapely.geometry import Polygon as SPoly

    from pipeline.fabrication.strokefont import text_size, text_strokes

    def box(centre, angle, h):
        w, _ = text_size(text, h)
        c, s = np.cos(angle), np.sin(angle)
        pts = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]]) * 1.1
        return SPoly(pts @ np.array([[c, s], [-s, c]]) + centre)

    h = height
    while True:
        for centre_of, angle in candidates:
            centre = centre_of(h)
            b = box(centre, angle, h)
            if poly.contains(b) and not any(b.intersects(t) for t in taken):
                taken.append(b)
                return text_strokes(text, h, centre, angle), True
        if h * 0.7 < min_height:
            centre_of, angle = candidates[0]
            return text_strokes(text, h, centre_of(h), angle), False
        h *= 0.7


def _fit_ratio(g, usable, config) -> float:
    """Largest factor ≤ ∞ by which footprint ``g`` could grow and still fit the usable sheet area."""
    from pipeline.fabrication.nesting import _angles, _rotated

    best = 0.0
    for ang in _angles(g, config.rotation, config.rotations):
        x0, y0, x1, y1 = _rotated(g, ang).bounds
        best = max(best, min(usable[0] / max(x1 - x0, 1e-300), usable[1] / max(y1 - y0, 1e-300)))
    return best


def _split_oversize(art, k: float, usable, config, rounds: int = 64):
    """Split pieces too large for the usable sheet (with room for tabs) until they fit or no clean
    split is left (:mod:`pipeline.fabrication.split`). Returns (artifact, number of splits)."""
    from shapely.geometry import MultiPoint

    from pipeline.fabrication.split import FlatPieces, split_piece, to_artifact

    fp = FlatPieces.from_artifact(art)
    room = config.tab_height + config.gap + 2 * config.kerf

    def too_big(p: int) -> bool:
        rows = fp.boundary_edges[fp.loop_offsets[p]:fp.loop_offsets[p + 1], 0]
        hull = MultiPoint(fp.uv[rows] * k).convex_hull.buffer(room)   # the bounds are those of the points
        return _fit_ratio(hull, usable, config) < 1.0

    splits, stuck = 0, set()
    for _ in range(rounds):
        big = [p for p in range(fp.pieces) if p not in stuck and too_big(p)]
        if not big:
            break
        for p in big:
            parts = split_piece(fp, p, np.radians(config.score_tolerance_deg))
            if parts is None:
                stuck.add(p)
            else:
                fp, splits = parts, splits + 1
    return (to_artifact(fp, art) if splits else art), splits


def _outlines(art, k, config, context) -> dict:
    """Pieces at ``k`` mm per uv unit with their tabs, seam runs, cut contours and nesting footprints."""
    import shapely
    from shapely.geometry import Polygon

    from pipeline.fabrication.pieces import chain_points, extract_pieces, split_runs
    from pipeline.fabrication.tabs import clean_union, place_tab, separate_contours

    pieces, seams = extract_pieces(art, k, config.score_tolerance_deg)
    P = len(pieces)

    with context.progress(total=P, desc="tabs and outlines", unit="piece") as bar:
        polys, self_overlap, valid = [], 0, []
        for pc in pieces:
            poly = Polygon(pc.outline)
            valid.append(poly.is_valid)
            if not poly.is_valid:
                self_overlap += 1
                poly = shapely.unary_union([g for g in getattr(shapely.make_valid(poly), "geoms", [shapely.make_valid(poly)])
                                            if g.geom_type in ("Polygon", "MultiPolygon")])
            polys.append(poly)

        # glue tabs, run by run
        tabs: list[list] = [[] for _ in range(P)]
        runs = []   # dicts: seam id, both sides' (piece, loop rows), tab side (0/1/None)
        for seam in seams:
            n = len(seam.rows)
            pts_a = chain_points(pieces[seam.piece], seam.rows)
            spans = split_runs(pts_a, config.tab_flatness)
            for m, (a, b) in enumerate(spans):
                sides = [(seam.piece, seam.rows[a:b]), (seam.partner_piece, seam.partner_rows[n - b:n - a])]
                side = None
                closed = sides[0][0] == sides[1][0] and np.max(np.linalg.norm(
                    chain_points(pieces[sides[0][0]], sides[0][1])
                    - chain_points(pieces[sides[1][0]], sides[1][1])[::-1], axis=1)) < 1e-3
                if config.tabs and not closed:
                    for j, (p, rows) in enumerate(sides):
                        owner = shapely.unary_union([polys[p]] + tabs[p])
                        tab = place_tab(chain_points(pieces[p], rows), owner, config.tab_height, config.tab_taper_deg)
                        if tab is not None:
                            tabs[p].append(tab)
                            side = j
                            break
                runs.append({"seam": seam.id, "id": str(seam.id) + (_letters(m) if len(spans) > 1 else ""),
                             "sides": sides, "tab_side": side, "closed": bool(closed)})

        cut_polys, footprints, area_mismatch = [], [], 0.0
        eps = 1e-4   # mm: removes union noise; slit tips narrower than 2·eps (far below any kerf) close
        for p in range(P):
            parts = clean_union([polys[p]] + tabs[p], eps)
            expect = polys[p].area + sum(t.area for t in tabs[p])
            got = sum(g.area for g in parts)
            area_mismatch = max(area_mismatch, abs(got - expect) / max(expect, 1e-300))
            parts = separate_contours(parts, 10 * eps)
            if config.kerf > 0:
                parts = [g.buffer(config.kerf / 2, join_style="mitre", mitre_limit=10.0) for g in parts]
            cut_polys.append(parts)
            footprints.append(shapely.unary_union(parts))
            bar.update()
    return {"pieces": pieces, "seams": seams, "polys": polys, "valid": valid, "tabs": tabs, "runs": runs,
            "cut_polys": cut_polys, "footprints": footprints, "self_overlap": self_overlap,
            "area_mismatch": area_mismatch}


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    from shapely.ops import polylabel

    from pipeline.errors import ConfigError
    from pipeline.fabrication import nesting
    from pipeline.fabrication.drawing import SheetDrawing, dashed
    from pipeline.fabrication.dxf import write_dxf
    from pipeline.fabrication.pieces import chain_points, scale_factor
    from pipeline.fabrication.render import assembly_png, sheet_png, write_pdf
    from pipeline.fabrication.svg import write_svg

    art = inputs["flatten"]
    W, H = config.sheet_size()
    usable = (W - 2 * config.margin, H - 2 * config.margin)
    k = k_requested = scale_factor(art, config.scale.fit, config.scale.axis, config.scale.factor)
    splits = 0
    if config.oversize == "split":
        art, splits = _split_oversize(art, k, usable, config)
    for _ in range(5):   # oversize: shrink — scale down until the largest piece (with its tabs) fits
        built = _outlines(art, k, config, context)
        need = min(_fit_ratio(g, usable, config) for g in built["footprints"])
        if config.oversize != "shrink" or need >= 1.0:
            break
        k *= 0.995 * need
    pieces, seams, polys, valid, tabs, runs, cut_polys, footprints = (built[key] for key in (
        "pieces", "seams", "polys", "valid", "tabs", "runs", "cut_polys", "footprints"))
    self_overlap, area_mismatch = built["self_overlap"], built["area_mismatch"]
    P = len(pieces)

    # nesting (pieces larger than the sheet: error or their own sheet)
    fits = []
    for p, g in enumerate(footprints):
        try:
            nesting.nest([g], W, H, config.margin, config.gap, config.rotation, step=max(usable))
            fits.append(True)
        except nesting.OversizePart as err:
            if config.oversize == "error":  # (split: a piece no line could divide cleanly gets its own sheet)
                raise ConfigError(f"sheets: piece P{p + 1} ({err.size[0]:.0f} × {err.size[1]:.0f} mm at this scale) "
                                  f"does not fit the usable {usable[0]:.0f} × {usable[1]:.0f} mm of a {config.sheet} "
                                  "sheet; choose a larger `sheet`, a smaller `scale.fit`, `oversize: shrink` or "
                                  "`oversize: own_sheet`") from None
            fits.append(False)
    normal = [p for p in range(P) if fits[p]]
    fallback = 0
    with context.progress(total=len(normal), desc="nesting", unit="piece") as bar:
        sub = [footprints[p] for p in normal]
        layout = nesting.nest(sub, W, H, config.margin, config.gap, config.rotation,
                                                  progress=bar.update, rotations=config.rotations) if sub else []
        if nesting.validate(sub, layout, W, H, config.margin, config.gap):
            fallback = 1
            layout = nesting.shelf(sub, W, H, config.margin, config.gap, config.rotation)
            problems = nesting.validate(sub, layout, W, H, config.margin, config.gap)
            if problems:
                raise RuntimeError("sheets: no valid layout: " + "; ".join(problems[:3]))
    n_sheets = 1 + max((pl.sheet for pl in layout), default=-1)
    place: dict[int, nesting.Placement] = {}
    sizes = [(W, H)] * n_sheets
    for q, pl in zip(normal, layout):
        place[q] = nesting.Placement(q, pl.sheet, pl.angle, pl.dx, pl.dy)
    for p in range(P):
        if not fits[p]:
            x0, y0, x1, y1 = footprints[p].bounds
            place[p] = nesting.Placement(p, len(sizes), 0.0, config.margin - x0, config.margin - y0)
            sizes.append((x1 - x0 + 2 * config.margin, y1 - y0 + 2 * config.margin))
    n_sheets = len(sizes)

    # drawings
    drawings = [SheetDrawing(w, h, border=config.sheet_border) for w, h in sizes]
    label_min = 0.8
    labels_json, labels_outside = [], 0
    taken: list[list] = [[] for _ in range(P)]     # label boxes placed so far, per piece (piece-local)
    for p in range(P):
        pl, d = place[p], drawings[place[p].sheet]
        for g in cut_polys[p]:
            for ring in [g.exterior, *g.interiors]:
                d.cut.append(pl.apply(np.asarray(ring.coords)[:-1]))
        for seg, ang in pieces[p].folds:
            (d.mountain if ang > 0 else d.valley).append(pl.apply(seg))
        if config.labels:
            c = polylabel(polys[p] if polys[p].geom_type == "Polygon" else max(polys[p].geoms, key=lambda g: g.area),
                          tolerance=0.1)
            strokes, inside = _label(f"P{p + 1}", polys[p], taken[p], [(lambda h, c=c: np.array([c.x, c.y]), 0.0)],
                                     config.label_height, label_min)
            labels_outside += not inside
            d.label.extend(pl.apply(s) for s in strokes)
            labels_json.append({"text": f"P{p + 1}", "piece": p + 1, "sheet": pl.sheet + 1,
                                "at": pl.apply(np.array([[c.x, c.y]]))[0].round(4).tolist()})
    seams_json = []
    for r in runs:
        entry = {"seam": r["seam"], "id": r["id"], "tab_side": r["tab_side"], "closed_slit": r["closed"], "sides": []}
        for j, (p, rows) in enumerate(r["sides"]):
            pts = chain_points(pieces[p], rows)
            placed = place[p].apply(pts)
            if r["tab_side"] == j:
                drawings[place[p].sheet].mountain.append(placed)
            entry["sides"].append({"piece": p + 1, "sheet": place[p].sheet + 1, "points": placed.round(6).tolist()})
        seams_json.append(entry)
    if config.labels:
        for r in _labelled_runs(runs, pieces):
            for p, rows in r["sides"]:
                pts = chain_points(pieces[p], rows)
                seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
                L = float(seg.sum())
                mid = min(int(np.searchsorted(np.cumsum(seg), 0.5 * L)), len(seg) - 1)
                order = sorted(range(len(seg)), key=lambda i: (abs(i - mid), i))
                cands = []
                for i in order:
                    a, b = pts[i], pts[i + 1]
                    t = (b - a) / max(seg[i], 1e-300)
                    inward = np.array([-t[1], t[0]])
                    for lift in (0.6, 1.6):
                        cands.append((lambda h, a=a, b=b, u=inward, d=lift: 0.5 * (a + b) + u * (0.5 * h + d * h),
                                      _readable(np.arctan2(t[1], t[0]))))
                h = min(0.75 * config.label_height, max(label_min, 0.5 * L))
                strokes, inside = _label(str(r["seam"]), polys[p], taken[p], cands, h, label_min)
                labels_outside += not inside
                pl = place[p]
                drawings[pl.sheet].label.extend(pl.apply(s) for s in strokes)
                at = np.mean(np.vstack(strokes), axis=0) if strokes else pts[0]
                labels_json.append({"text": str(r["seam"]), "seam": r["seam"], "piece": p + 1, "sheet": pl.sheet + 1,
                                    "at": pl.apply(at[None])[0].round(4).tolist()})
    if config.dashed_folds:
        for d in drawings:
            d.mountain = [s for pl in d.mountain for s in dashed(pl, config.dash, config.dash_gap)]
            d.valley = [s for pl in d.valley for s in dashed(pl, config.dash, config.dash_gap)]

    # files
    out = Path(context.workdir)
    (out / "sheets").mkdir(parents=True, exist_ok=True)
    titles = []
    with context.progress(total=n_sheets, desc="writing", unit="sheet") as bar:
        for s, d in enumerate(drawings):
            stem = out / "sheets" / f"sheet-{s + 1:02d}"
            write_dxf(d, stem.with_suffix(".dxf"), config.dxf_version)
            write_svg(d, stem.with_suffix(".svg"))
            titles.append(f"sheet {s + 1}/{n_sheets} ({d.width:.0f} × {d.height:.0f} mm)")
            sheet_png(d, stem.with_suffix(".png"), titles[-1])
            bar.update()
    piece_face = np.asarray(art.face_fields["piece"])
    write_pdf(drawings, out / "sheets.pdf", art.V, art.F, piece_face, titles)
    assembly_png(out / "assembly.png", art.V, art.F, piece_face)

    piece_area = [sum(g.area for g in cut_polys[p]) for p in range(P)]
    sheet_area = [w * h for w, h in sizes]
    used = [sum(piece_area[p] for p in range(P) if place[p].sheet == s) / sheet_area[s] for s in range(n_sheets)]
    full = [u for s, u in enumerate(used[:-1]) if _fits_sheet(s, sizes, W, H)]
    cut_len = sum(_length(c, True) for d in drawings for c in d.cut)
    score_len = sum(_length(c, False) for d in drawings for c in d.mountain + d.valley)
    metrics = {
        "sheets": n_sheets, "utilisation": sum(piece_area) / sum(sheet_area),
        "utilisation_min_full": min(full) if full else float("nan"),
        "pieces": P, "seams": len(seams), "tabs": sum(len(t) for t in tabs),
        "tabs_dropped": sum(r["tab_side"] is None and not r["closed"] for r in runs) if config.tabs else 0,
        "closed_slits": sum(r["closed"] for r in runs),
        "cut_length_mm": cut_len, "score_length_mm": score_len, "mm_per_unit": k,
        "pieces_not_simple": self_overlap, "labels_outside": labels_outside,
        "scale_shrink": k / k_requested, "oversize_pieces": P - len(normal), "pieces_split": splits, "fallback_layout": fallback, "cut_area_mismatch": area_mismatch,
    }
    sheets_json = {
        "units": "mm", "mm_per_unit": k, "mm_per_unit_requested": k_requested, "sheet": config.sheet, "sheet_sizes": [list(s) for s in sizes],
        "margin": config.margin, "gap": config.gap, "kerf": config.kerf, "dxf_version": config.dxf_version,
        "files": [f"sheets/sheet-{s + 1:02d}.{ext}" for s in range(n_sheets) for ext in ("dxf", "svg", "png")]
        + ["sheets.pdf", "assembly.png"],
        "pieces": [{"piece": p + 1, "sheet": place[p].sheet + 1, "angle_rad": round(place[p].angle, 12),
                    "offset_mm": [round(place[p].dx, 6), round(place[p].dy, 6)],
                    "area_mm2": round(piece_area[p], 4), "tabs": len(tabs[p]),
                    "tab_area_mm2": round(sum(t.area for t in tabs[p]), 6), "outline_simple": bool(valid[p])} for p in range(P)],
        "seams": seams_json, "labels": labels_json, "utilisation_per_sheet": [round(u, 6) for u in used],
    }
    (out / "sheets.json").write_text(json.dumps(sheets_json, indent=1, sort_keys=True) + "\n")
    return _artifact(art, pieces, place, drawings, sizes, k, metrics)


def _labelled_runs(runs: list[dict], pieces) -> list[dict]:
    """The run of each seam that carries the seam's ID on both partners: its longest open run (closed
    slits need no ID). One ID per seam, not per run, keeps small pieces legible; the seam is the
    contiguous stretch of outline on both pieces, so one ID is enough to find the partner."""
    from pipeline.fabrication.pieces import chain_points

    best: dict[int, tuple[float, dict]] = {}
    for r in runs:
        if r["closed"]:
            continue
        p, rows = r["sides"][0]
        length = float(np.linalg.norm(np.diff(chain_points(pieces[p], rows), axis=0), axis=1).sum())
        if r["seam"] not in best or length > best[r["seam"]][0]:
            best[r["seam"]] = (length, r)
    return [best[k][1] for k in sorted(best)]


def _fits_sheet(s, sizes, W, H) -> bool:
    return sizes[s] == (W, H)


def _length(pl, closed) -> float:
    pts = np.vstack([pl, pl[:1]]) if closed else pl
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))


def _artifact(art, pieces, place, drawings, sizes, k, metrics) -> MeshArtifact:
    uv = np.asarray(art.vertex_fields["uv"]) * k
    F = np.asarray(art.F)
    piece_face = np.asarray(art.face_fields["piece"])
    vpiece = np.zeros(len(uv), dtype=np.int64)
    vpiece[F.ravel()] = np.repeat(piece_face, 3)
    shifts = np.cumsum([0.0] + [w + 20.0 for w, _ in sizes])
    XY = np.zeros((len(uv), 3))
    be, off = art.arrays["boundary_edges"], art.arrays["loop_offsets"]
    for p, pc in enumerate(pieces):
        sel = vpiece == p
        origin = uv[be[off[p]:off[p + 1], 0]].min(axis=0)
        XY[sel, :2] = place[p].apply(uv[sel] - origin) + [shifts[place[p].sheet], 0.0]
    pts, offs, layer, sheet, closed = [], [0], [], [], []
    for s, d in enumerate(drawings):
        for li, (name, polylines, is_closed) in enumerate(d.layers()):
            for pl in polylines:
                pts.append(np.asarray(pl))
                offs.append(offs[-1] + len(pl))
                layer.append(LAYER_NAMES.index(name))
                sheet.append(s)
                closed.append(is_closed)
    arrays = {"poly_points": np.vstack(pts) if pts else np.zeros((0, 2)), "poly_offsets": np.asarray(offs, np.int64),
              "poly_layer": np.asarray(layer, np.int64), "poly_sheet": np.asarray(sheet, np.int64),
              "poly_closed": np.asarray(closed, bool), "sheet_size": np.asarray(sizes, np.float64)}
    sheet_face = np.array([place[p].sheet for p in piece_face], dtype=np.int64) if len(piece_face) else piece_face
    return MeshArtifact(V=XY, F=F, face_fields={"piece": piece_face, "sheet": sheet_face}, arrays=arrays,
                        metrics=metrics, info={"layers": list(LAYER_NAMES)})


def preview(artifact: MeshArtifact, path: Path) -> None:
    """All sheets side by side, drawn from the artifact's polylines."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from pipeline.fabrication.drawing import LAYERS

    a = artifact.arrays
    sizes = a["sheet_size"]
    shifts = np.cumsum([0.0] + [w + 20.0 for w, _ in sizes])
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
