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
