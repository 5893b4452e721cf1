"""One laid-out sheet as plain polylines in millimetres (y up), and the layer table every writer uses."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# name: (AutoCAD colour index, RGB hex, DXF linetype, SVG dash pattern in mm or None, plotted)
LAYERS = {
    "CUT": (1, "#ff0000", "Continuous", None, True),
    "SCORE_MOUNTAIN": (5, "#0000ff", "DASHDOT", "4 1.5 0.5 1.5", True),
    "SCORE_VALLEY": (5, "#0000ff", "DASHED", "3 1.5", True),
    "LABEL": (3, "#00a000", "Continuous", None, True),
    "SHEET": (8, "#808080", "Continuous", None, False),
}


@dataclass
class SheetDrawing:
    width: float
    height: float
    cut: list[np.ndarray] = field(default_factory=list)        # closed contours (first point not repeated)
    mountain: list[np.ndarray] = field(default_factory=list)   # open polylines
    valley: list[np.ndarray] = field(default_factory=list)
    label: list[np.ndarray] = field(default_factory=list)
    border: bool = True                                         # draw the sheet outline on layer SHEET

    def layers(self):
        """(layer, polylines, closed) in drawing order, the sheet border first."""
        border = np.array([[0, 0], [self.width, 0], [self.width, self.height], [0, self.height]], dtype=float)
        return [("SHEET", [border] if self.border else [], True), ("CUT", self.cut, True), ("SCORE_MOUNTAIN", self.mountain, False),
                ("SCORE_VALLEY", self.valley, False), ("LABEL", self.label, False)]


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


def draw_sheets(sizes: list, place: dict, pieces, cut_polys: list, runs: list, labels: list,
                border: bool = True, dash: tuple[float, float] | None = None) -> list[SheetDrawing]:
    """One :class:`SheetDrawing` per sheet size: each piece's cut contours and its fold score lines
    (mountain for dihedral > 0), the joint of every glue tab as a mountain score line on the tab's
    piece, and the label strokes, all moved by the piece's placement (``place[piece]``, a
    :class:`~pipeline.fabrication.nesting.Placement`); with ``dash = (dash, gap)`` the score lines are
    cut into physical dashes (:func:`dashed`)."""
    from pipeline.fabrication.pieces import chain_points

    drawings = [SheetDrawing(w, h, border=border) for w, h in sizes]
    for p in range(len(pieces)):
        pl, d = place[p], drawings[place[p].sheet]
        for g in cut_polys[p]:
            for ring in [g.exterior, *g.interiors]:
                d.cut.append(pl.apply(np.asarray(ring.coords)[:-1]))
        for seg, ang in pieces[p].folds:
            (d.mountain if ang > 0 else d.valley).append(pl.apply(seg))
    for r in runs:
        if r["tab_side"] is not None:
            p, rows = r["sides"][r["tab_side"]]
            drawings[place[p].sheet].mountain.append(place[p].apply(chain_points(pieces[p], rows)))
    for lab in labels:
        pl = place[lab.piece]
        drawings[pl.sheet].label.extend(pl.apply(s) for s in lab.strokes)
    if dash is not None:
        for d in drawings:
            d.mountain = [s for pl in d.mountain for s in dashed(pl, *dash)]
            d.valley = [s for pl in d.valley for s in dashed(pl, *dash)]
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
