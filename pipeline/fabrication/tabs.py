"""Glue tabs: a tapered flap outside one copy of each glued run, unioned with its piece's outline.

A tab is accepted only if it lies outside its piece and clear of the piece's other tabs (it may touch
them at a corner); otherwise it is shrunk, then tried on the partner copy, then dropped (counted).
The joint between a tab and its piece becomes a mountain score line: tabs fold behind the sheet.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon


def tab_polygon(pts: np.ndarray, height: float, taper_deg: float) -> Polygon | None:
    """Trapezoid on the right of the directed run ``pts`` (k,2) (the piece lies on its left): base on
    the run, far side parallel to the chord at ``height`` (at most a third of the chord) beyond the
    run's bulge, sides tapered by ``taper_deg`` from the chord direction (clamped to leave at least
    10 % of the chord)."""
    a, b = pts[0], pts[-1]
    chord = float(np.linalg.norm(b - a))
    if chord <= 0 or height <= 0:
        return None
    t = (b - a) / chord
    n = np.array([t[1], -t[0]])
    height = min(height, chord / 3.0)
    bulge = max(0.0, float(np.max((pts - a) @ n)))
    h = bulge + height
    inset = min(h / np.tan(np.radians(taper_deg)), 0.45 * chord)
    far = [b + h * n - inset * t, a + h * n + inset * t]
    poly = Polygon(np.vstack([pts, far]))
    return poly if poly.is_valid and poly.area > 0 else None


def place_tab(pts, owner_area, height, taper_deg, shrink=(1.0, 0.6, 0.35)):
    """The largest acceptable tab on ``pts`` given the area it must stay clear of, or None."""
    for f in shrink:
        tab = tab_polygon(pts, height * f, taper_deg)
        if tab is None:
            continue
        core = tab.buffer(-1e-4 * height * f, join_style="mitre")
        if core.is_empty or not core.intersects(owner_area):
            return tab
    return None


def clean_union(polys, eps: float) -> list[Polygon]:
    """Union, with the zero-area spikes and slivers a union leaves removed (+eps then −eps buffer)."""
    u = shapely.unary_union([p for p in polys if p is not None and not p.is_empty])
    u = u.buffer(eps, join_style="mitre", mitre_limit=10.0).buffer(-eps, join_style="mitre", mitre_limit=10.0)
    return [g for g in getattr(u, "geoms", [u]) if isinstance(g, Polygon) and g.area > 0]


def separate_contours(parts: list[Polygon], bridge: float) -> list[Polygon]:
    """Make a piece's contours pairwise disjoint, as a cutter needs: parts touching at a point (pinches
    of a self-overlapping outline) are joined by a ``bridge``-wide outward buffer, and holes touching the
    outer contour (slits) are left uncut."""
    if len(parts) > 1:
        u = shapely.unary_union(parts).buffer(bridge, join_style="mitre", mitre_limit=10.0)
        parts = [g for g in getattr(u, "geoms", [u]) if isinstance(g, Polygon) and g.area > 0]
    out = []
    for g in parts:
        holes = [r for r in g.interiors if not r.intersects(g.exterior)]
        holes = [r for i, r in enumerate(holes) if not any(r.intersects(h) for h in holes[:i] + holes[i + 1:])]
        out.append(Polygon(g.exterior, holes))
    return out
