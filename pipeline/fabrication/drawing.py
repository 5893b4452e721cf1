"""One laid-out sheet as plain polylines in millimetres (y up), the layer table every writer uses, the
cutting order of the contours, and print-and-cut registration marks.

Every writer emits the layers in :meth:`SheetDrawing.layers` order: what is printed or drawn first
(registration marks, labels, bend guides), then the score lines, the tab folds, and the CUT contours
last (cutting frees the pieces, which may then shift); within CUT the inner contours (holes, and
anything inside a hole) come before the contour that holds them (:func:`cut_order`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# name: (AutoCAD colour index, RGB hex, DXF linetype, SVG dash pattern in mm or None, plotted)
LAYERS = {
    "CUT": (1, "#ff0000", "Continuous", None, True),
    "SCORE_MOUNTAIN": (5, "#0000ff", "DASHDOT", "4 1.5 0.5 1.5", True),
    "SCORE_VALLEY": (5, "#0000ff", "DASHED", "3 1.5", True),
    "TAB_FOLD": (5, "#0000ff", "DASHDOT", "4 1.5 0.5 1.5", True),
    "LABEL": (3, "#00a000", "Continuous", None, True),
    "BEND_GUIDE": (9, "#b0b0ff", "DOT", "0.5 1.5", False),
    "REGISTRATION": (7, "#000000", "Continuous", None, True),
    "SHEET": (8, "#808080", "Continuous", None, False),
}
#: layers whose closed polylines are filled (printed solid), not stroked
FILLED_LAYERS = ("REGISTRATION",)


@dataclass
class SheetDrawing:
    width: float
    height: float
    cut: list[np.ndarray] = field(default_factory=list)        # closed contours (first point not repeated)
    mountain: list[np.ndarray] = field(default_factory=list)   # open polylines: creases and joined seams
    valley: list[np.ndarray] = field(default_factory=list)
    label: list[np.ndarray] = field(default_factory=list)
    border: bool = True                                         # draw the sheet outline on layer SHEET
    tab_fold: list[np.ndarray] = field(default_factory=list)   # open polylines: the joint of every glue tab
    guide: list[np.ndarray] = field(default_factory=list)      # open polylines: bend guides along the rulings
    marks: list[np.ndarray] = field(default_factory=list)      # closed, filled: registration marks

    def layers(self):
        """(layer, polylines, closed) in drawing order (module docstring): the sheet border first, CUT last."""
        border = np.array([[0, 0], [self.width, 0], [self.width, self.height], [0, self.height]], dtype=float)
        return [("SHEET", [border] if self.border else [], True), ("REGISTRATION", self.marks, True),
                ("LABEL", self.label, False), ("BEND_GUIDE", self.guide, False),
                ("SCORE_MOUNTAIN", self.mountain, False), ("SCORE_VALLEY", self.valley, False),
                ("TAB_FOLD", self.tab_fold, False), ("CUT", self.cut, True)]


def cut_order(contours: list[np.ndarray]) -> list[int]:
    """Indices of the closed ``contours`` (each (k,2), not crossing one another) in cutting order:
    deepest first, where the depth of a contour is the number of other contours around it (a hole of a
    piece has depth 1, a piece placed inside that hole depth 2), ties in the given order. A contour is
    never cut after the one that holds it, so the material around an inner cut is still attached."""
    import shapely
    from shapely.geometry import Polygon

    if len(contours) < 2:
        return list(range(len(contours)))
    polys = [shapely.make_valid(g) if not g.is_valid else g for g in (Polygon(c) for c in contours)]
    inner, outer = shapely.STRtree(polys).query(polys, predicate="within")
    keep = inner != outer
    depth = np.bincount(inner[keep], minlength=len(polys))
    return sorted(range(len(polys)), key=lambda i: (-depth[i], i))


def registration_marks(width: float, height: float, inset: float, size: float,
                       line: float = 0.5, leg: float = 20.0) -> list[np.ndarray]:
    """Print-and-cut registration marks (closed polygons, printed solid) at the corners of a ``width`` ×
    ``height`` mm sheet, ``inset`` mm from its edges, in the three-mark layout of desktop print-and-cut
    plotters (Silhouette-style; Cricut-style machines read a printed frame of their own): a ``size`` mm
    square at the top left, and L-shaped corners (legs ``leg`` mm long, ``line`` mm thick) at the top
    right and the bottom left. The cutter's optical sensor finds them after printing and aligns the cut."""
    def ell(cx, cy, sx, sy):       # corner (cx, cy), legs running towards +x·sx and +y·sy
        pts = [(0, 0), (leg, 0), (leg, line), (line, line), (line, leg), (0, leg)]
        return np.array([[cx + sx * x, cy + sy * y] for x, y in pts], dtype=float)  # sx = sy: counter-clockwise

    square = np.array([[inset, height - inset - size], [inset + size, height - inset - size],
                       [inset + size, height - inset], [inset, height - inset]], dtype=float)
    return [square, ell(width - inset, height - inset, -1, -1), ell(inset, inset, 1, 1)]


def dashed(polyline: np.ndarray, dash: float, gap: float) -> list[np.ndarray]:
    """Split a polyline into physical dashes (for blade cutters that ignore linetypes)."""
    pts = np.asarray(polyline, dtype=np.float64)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    out = []
    start = 0.0
    while start < total - 1e-12:
        end = min(start + dash, total)
        inner = s[(s > start) & (s < end)]
        ts = np.concatenate([[start], inner, [end]])
        out.append(np.column_stack([np.interp(ts, s, pts[:, 0]), np.interp(ts, s, pts[:, 1])]))
        start = end + gap
    return out


SHEET_SPACING_MM = 20.0   # gap between consecutive sheets when they are shown side by side


def polyline_length(polyline: np.ndarray, closed: bool) -> float:
    """Length of a polyline (with the closing segment when ``closed``)."""
    pts = np.vstack([polyline, polyline[:1]]) if closed else polyline
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))


def joined_seam_scores(piece, rows: list[int], fold_tolerance: float) -> list[tuple[np.ndarray, float]]:
    """Score lines along a glued run that stays joined in the sheet (a closed slit): the run's loop
    edges ``rows`` of ``piece`` whose 3-D dihedral bends more than ``fold_tolerance`` rad, merged into
    polylines of one fold direction: ``[(points (k,2), signed angle of the first edge)]``."""
    from pipeline.fabrication.pieces import chain_points

    pts = chain_points(piece, rows)
    ang = np.asarray(piece.edge_dihedral)[np.asarray(rows) % len(piece.outline)]
    out, start = [], None
    for i in range(len(rows) + 1):
        scored = i < len(rows) and abs(ang[i]) > fold_tolerance
        same = start is not None and scored and (ang[i] > 0) == (ang[start] > 0)
        if start is not None and not same:
            out.append((pts[start:i + 1], float(ang[start])))
            start = None
        if scored and start is None:
            start = i
    return out


def draw_sheets(sizes: list, place: dict, pieces, cut_polys: list, runs: list, labels: list,
                border: bool = True, dash: tuple[float, float] | None = None, guides: list | None = None,
                marks: tuple[float, float] | None = None, fold_tolerance: float = np.radians(0.05)) -> list[SheetDrawing]:
    """One :class:`SheetDrawing` per sheet size: each piece's cut contours (in :func:`cut_order`) and its
    crease score lines (``piece.folds``; mountain for dihedral > 0), the joined seams (closed slits)
    scored where they bend more than ``fold_tolerance`` rad (:func:`joined_seam_scores`), the joint of
    every glue tab on TAB_FOLD, the label strokes and, when given, the bend guides (``guides[piece]``:
    segments in piece coordinates), all moved by the piece's placement (``place[piece]``, a
    :class:`~pipeline.fabrication.nesting.Placement`); ``marks = (inset, size)`` adds registration marks
    (:func:`registration_marks`); with ``dash = (dash, gap)`` the score lines and tab folds are cut into
    physical dashes (:func:`dashed`)."""
    from pipeline.fabrication.pieces import chain_points

    drawings = [SheetDrawing(w, h, border=border) for w, h in sizes]
    for p in range(len(pieces)):
        pl, d = place[p], drawings[place[p].sheet]
        for g in cut_polys[p]:
            for ring in [g.exterior, *g.interiors]:
                d.cut.append(pl.apply(np.asarray(ring.coords)[:-1]))
        for seg, ang in pieces[p].folds:
            (d.mountain if ang > 0 else d.valley).append(pl.apply(seg))
        for seg in (guides[p] if guides is not None else []):
            d.guide.append(pl.apply(seg))
    for r in runs:
        if r["closed"]:
            p, rows = r["sides"][0]
            for seg, ang in joined_seam_scores(pieces[p], rows, fold_tolerance):
                d = drawings[place[p].sheet]
                (d.mountain if ang > 0 else d.valley).append(place[p].apply(seg))
        elif r["tab_side"] is not None:
            p, rows = r["sides"][r["tab_side"]]
            drawings[place[p].sheet].tab_fold.append(place[p].apply(chain_points(pieces[p], rows)))
    for lab in labels:
        pl = place[lab.piece]
        drawings[pl.sheet].label.extend(pl.apply(s) for s in lab.strokes)
    for d in drawings:
        d.cut = [d.cut[i] for i in cut_order(d.cut)]
        if marks is not None:
            d.marks = registration_marks(d.width, d.height, *marks)
        if dash is not None:
            d.mountain, d.valley, d.tab_fold = ([s for pl in lines for s in dashed(pl, *dash)]
                                                for lines in (d.mountain, d.valley, d.tab_fold))
    return drawings


def seam_records(runs: list, pieces, place: dict) -> list[dict]:
    """Per glued run (for ``sheets.json``): seam, printed ID, tab side, whether it is a closed slit, and
    both sides' piece and sheet (1-based) with the placed points (mm, 6 decimals)."""
    from pipeline.fabrication.pieces import chain_points

    out = []
    for r in runs:
        entry = {"seam": r["seam"], "id": r["id"], "tab_side": r["tab_side"], "closed_slit": r["closed"], "sides": []}
        for p, rows in r["sides"]:
            placed = place[p].apply(chain_points(pieces[p], rows))
            entry["sides"].append({"piece": p + 1, "sheet": place[p].sheet + 1, "points": placed.round(6).tolist()})
        out.append(entry)
    return out


def label_records(labels: list, place: dict) -> list[dict]:
    """Per :class:`~pipeline.fabrication.labels.Label` (for ``sheets.json``): text, piece and sheet
    (1-based), the placed anchor (mm, 4 decimals) and the seam of a seam ID."""
    out = []
    for lab in labels:
        pl = place[lab.piece]
        rec = {"text": lab.text, "piece": lab.piece + 1, "sheet": pl.sheet + 1,
               "at": pl.apply(lab.at[None])[0].round(4).tolist()}
        if lab.seam is not None:
            rec["seam"] = lab.seam
        out.append(rec)
    return out


def placed_vertices(uv: np.ndarray, F: np.ndarray, piece_face: np.ndarray, boundary_edges: np.ndarray,
                    loop_offsets: np.ndarray, place: dict, sizes: list) -> np.ndarray:
    """``(n,3)`` the flattened vertices ``uv`` (mm) as placed: each piece moved so its outline's lower
    left corner is the origin, then by its placement, sheet ``s`` shifted right by the widths of the
    sheets before it plus :data:`SHEET_SPACING_MM` each; z = 0."""
    vpiece = np.zeros(len(uv), dtype=np.int64)
    vpiece[F.ravel()] = np.repeat(piece_face, 3)
    shifts = np.cumsum([0.0] + [w + SHEET_SPACING_MM for w, _ in sizes])
    XY = np.zeros((len(uv), 3))
    for p in range(len(loop_offsets) - 1):
        sel = vpiece == p
        origin = uv[boundary_edges[loop_offsets[p]:loop_offsets[p + 1], 0]].min(axis=0)
        XY[sel, :2] = place[p].apply(uv[sel] - origin) + [shifts[place[p].sheet], 0.0]
    return XY


def polyline_table(drawings: list[SheetDrawing], layer_names: tuple) -> dict:
    """Every drawn polyline of every sheet as flat arrays: ``poly_points`` (CSR over ``poly_offsets``),
    ``poly_layer`` (index into ``layer_names``), ``poly_sheet``, ``poly_closed``."""
    pts, offs, layer, sheet, closed = [], [0], [], [], []
    for s, d in enumerate(drawings):
        for name, polylines, is_closed in d.layers():
            for pl in polylines:
                pts.append(np.asarray(pl))
                offs.append(offs[-1] + len(pl))
                layer.append(layer_names.index(name))
                sheet.append(s)
                closed.append(is_closed)
    return {"poly_points": np.vstack(pts) if pts else np.zeros((0, 2)), "poly_offsets": np.asarray(offs, np.int64),
            "poly_layer": np.asarray(layer, np.int64), "poly_sheet": np.asarray(sheet, np.int64),
            "poly_closed": np.asarray(closed, bool)}
