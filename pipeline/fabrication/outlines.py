"""Cut outlines of the pieces: piece polygons, a glue tab per straight run of every seam, and the
cuttable contours (piece ∪ tabs, cleaned, pinches bridged, offset by half the kerf) whose union is
what the nester places.

A run whose two copies coincide in the plane (a slit the flatten stage left zero-wide, both copies
within 1e-3 mm) is already joined: it gets no tab.  Each run's tab goes on the first side where
:func:`~pipeline.fabrication.tabs.place_tab` finds room against the piece and its tabs so far.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from pipeline.fabrication.labels import letters
from pipeline.fabrication.pieces import chain_points, split_runs
from pipeline.fabrication.tabs import clean_union, place_tab, separate_contours


@dataclass(frozen=True)
class OutlineSettings:
    """Glue tabs (``tabs`` on or off, ``tab_height`` mm, ``tab_taper_deg``), the chord tolerance
    ``tab_flatness`` (mm) that splits seams into runs, and the laser ``kerf`` (mm)."""

    tabs: bool
    tab_height: float
    tab_taper_deg: float
    tab_flatness: float
    kerf: float


@dataclass(frozen=True)
class Outlines:
    """Result of :func:`piece_outlines`, per piece: ``polys`` (the outline polygon; a self-touching
    outline as its cleaned union), ``valid`` (the outline was a simple polygon), ``overlapping``
    (the outline crosses or covers itself, :func:`outline_overlaps_itself`), ``tabs`` (tab
    polygons), ``cut_polys`` (cuttable contours), ``footprints`` (their union); ``runs`` (dicts:
    ``seam``, the printed ``id`` — the seam's, with :func:`~pipeline.fabrication.labels.letters` when
    it has several runs — ``sides`` = both (piece, loop rows), ``tab_side`` 0/1/None, ``closed``); the
    number of outlines that were not simple and the largest relative mismatch between the cut area
    and piece + tab area."""

    polys: list
    valid: list
    overlapping: list
    tabs: list
    runs: list
    cut_polys: list
    footprints: list
    self_overlap: int
    area_mismatch: float


def outline_overlaps_itself(ring: Polygon, repaired, rel: float = 1e-9) -> bool:
    """Whether the outline ``ring`` (an invalid polygon) crosses or covers itself, rather than only
    touching itself at points (a slit tip, where two copies of one vertex meet): touching leaves the
    signed (shoelace) area of the ring equal to the area of its ``make_valid`` repair ``repaired``,
    while a crossing lobe enters the shoelace sum with the opposite sign and a doubly covered region
    twice. Equal within ``rel`` of the area: round-off that turns a touch into a crossing of 1e-14 mm
    counts as touching, as it should."""
    shoelace = ring.area  # GEOS sums the ring's signed trapezoids: a crossing lobe counts negative
    return abs(shoelace - repaired.area) > rel * max(shoelace, repaired.area, 1e-300)


def piece_polygons(pieces) -> tuple[list, list, list, int]:
    """``(polygons, valid, overlapping, not simple)``: each piece's outline as a polygon; an outline
    that touches or overlaps itself becomes the union of the polygonal parts of its ``make_valid``
    repair; ``overlapping`` marks those that cross or cover themselves (:func:`outline_overlaps_itself`)."""
    polys, self_overlap, valid, overlapping = [], 0, [], []
    for pc in pieces:
        poly = Polygon(pc.outline)
        valid.append(poly.is_valid)
        overlapping.append(False)
        if not poly.is_valid:
            self_overlap += 1
            fixed = shapely.make_valid(poly)
            repaired = shapely.unary_union([g for g in getattr(fixed, "geoms", [fixed])
                                            if g.geom_type in ("Polygon", "MultiPolygon")])
            overlapping[-1] = outline_overlaps_itself(poly, repaired)
            poly = repaired
        polys.append(poly)
    return polys, valid, overlapping, self_overlap


def glue_runs(pieces, seams, polys: list, settings: OutlineSettings) -> tuple[list, list]:
    """``(tabs per piece, runs)``: every seam split into runs that stay within ``tab_flatness`` of their
    chord (:func:`~pipeline.fabrication.pieces.split_runs`), each with a tab on one side unless tabs are
    off, none fits, or the run is a closed slit (module docstring)."""
    P = len(pieces)
    tabs: list[list] = [[] for _ in range(P)]
    runs = []
    for seam in seams:
        n = len(seam.rows)
        pts_a = chain_points(pieces[seam.piece], seam.rows)
        spans = split_runs(pts_a, settings.tab_flatness)
        for m, (a, b) in enumerate(spans):
            sides = [(seam.piece, seam.rows[a:b]), (seam.partner_piece, seam.partner_rows[n - b:n - a])]
            side = None
            closed = sides[0][0] == sides[1][0] and np.max(np.linalg.norm(
                chain_points(pieces[sides[0][0]], sides[0][1])
                - chain_points(pieces[sides[1][0]], sides[1][1])[::-1], axis=1)) < 1e-3
            if settings.tabs and not closed:
                for j, (p, rows) in enumerate(sides):
                    owner = shapely.unary_union([polys[p]] + tabs[p])
                    tab = place_tab(chain_points(pieces[p], rows), owner, settings.tab_height, settings.tab_taper_deg)
                    if tab is not None:
                        tabs[p].append(tab)
                        side = j
                        break
            runs.append({"seam": seam.id, "id": str(seam.id) + (letters(m) if len(spans) > 1 else ""),
                         "sides": sides, "tab_side": side, "closed": bool(closed)})
    return tabs, runs


def cut_contours(polys: list, tabs: list, kerf: float, progress=None) -> tuple[list, list, float]:
    """``(contours per piece, footprints, area mismatch)``: piece ∪ tabs cleaned of union noise
    (``eps`` = 1e-4 mm: slit tips narrower than 2·eps, far below any kerf, close), pinched parts
    bridged (:func:`~pipeline.fabrication.tabs.separate_contours`), offset by ``kerf``/2 (mitred);
    the footprint is their union; the mismatch is ``max |A_cut − A_piece − A_tabs| / (A_piece + A_tabs)``
    before the offset.  ``progress()`` is called once per piece."""
    cut_polys, footprints, area_mismatch = [], [], 0.0
    eps = 1e-4   # mm: removes union noise; slit tips narrower than 2·eps (far below any kerf) close
    for p in range(len(polys)):
        parts = clean_union([polys[p]] + tabs[p], eps)
        expect = polys[p].area + sum(t.area for t in tabs[p])
        got = sum(g.area for g in parts)
        area_mismatch = max(area_mismatch, abs(got - expect) / max(expect, 1e-300))
        parts = separate_contours(parts, 10 * eps)
        if kerf > 0:
            parts = [g.buffer(kerf / 2, join_style="mitre", mitre_limit=10.0) for g in parts]
        cut_polys.append(parts)
        footprints.append(shapely.unary_union(parts))
        if progress is not None:
            progress()
    return cut_polys, footprints, area_mismatch


def piece_outlines(pieces, seams, settings: OutlineSettings, progress=None) -> Outlines:
    """:func:`piece_polygons`, :func:`glue_runs` and :func:`cut_contours` of the pieces and seams of
    :func:`~pipeline.fabrication.pieces.extract_pieces`."""
    polys, valid, overlapping, self_overlap = piece_polygons(pieces)
    tabs, runs = glue_runs(pieces, seams, polys, settings)
    cut_polys, footprints, area_mismatch = cut_contours(polys, tabs, settings.kerf, progress)
    return Outlines(polys=polys, valid=valid, overlapping=overlapping, tabs=tabs, runs=runs, cut_polys=cut_polys,
                    footprints=footprints, self_overlap=self_overlap, area_mismatch=area_mismatch)
