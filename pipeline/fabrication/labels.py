"""Labels on the pieces: the piece number ``P<n>`` at its pole of inaccessibility and the ID of each
seam on both partners, in single-stroke text (:mod:`pipeline.fabrication.strokefont`).

A label goes at the first candidate position whose box (the text's extent × 1.1) lies inside its
piece and clear of the labels already placed there, trying every candidate at each height from the
requested one down by factors of 0.7; one that fits nowhere goes at the first candidate, smallest
size, and counts as outside.  A seam carries one ID, on its longest open run (:func:`labelled_runs`):
candidates along each edge of that run, middle edge first, at two inward offsets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.fabrication.pieces import chain_points


@dataclass(frozen=True)
class Label:
    """One placed label, in piece-local millimetres: ``text``, the (0-based) ``piece``, the ``seam`` ID
    (None for a piece number), its ``strokes`` (open polylines), an anchor point ``at`` (2,) and whether
    it fitted ``inside`` its piece."""

    text: str
    piece: int
    seam: int | None
    strokes: list
    at: np.ndarray
    inside: bool


def letters(m: int) -> str:
    """0 -> a, 25 -> z, 26 -> aa, ... (tells the runs of one seam apart: 7a, 7b)."""
    out = ""
    m += 1
    while m:
        m, rem = divmod(m - 1, 26)
        out = chr(97 + rem) + out
    return out


def readable_angle(angle: float) -> float:
    """``angle`` (radians) turned by π where needed so text along it reads left to right: in
    [−π/2, π/2]."""
    a = (angle + np.pi) % (2 * np.pi) - np.pi
    return a - np.pi if a > np.pi / 2 else a + np.pi if a < -np.pi / 2 else a


def place_label(text: str, poly, taken: list, candidates: list, height: float, min_height: float):
    """``(strokes, fitted)``: ``text`` at the first candidate ``(centre(h) -> point, angle)`` whose box
    lies inside ``poly`` and clear of the boxes in ``taken`` (the box is appended), trying every
    candidate at each height from ``height`` down (× 0.7) to ``min_height``; otherwise at the first
    candidate, smallest size, and ``fitted`` is False."""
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


def labelled_runs(runs: list[dict], pieces) -> list[dict]:
    """The run of each seam that carries the seam's ID on both partners: its longest open run (closed
    slits need no ID), in seam order. One ID per seam, not per run, keeps small pieces legible; the
    seam is the contiguous stretch of outline on both pieces, so one ID is enough to find the partner."""
    best: dict[int, tuple[float, dict]] = {}
    for r in runs:
        if r["closed"]:
            continue
        p, rows = r["sides"][0]
        length = float(np.linalg.norm(np.diff(chain_points(pieces[p], rows), axis=0), axis=1).sum())
        if r["seam"] not in best or length > best[r["seam"]][0]:
            best[r["seam"]] = (length, r)
    return [best[k][1] for k in sorted(best)]


def piece_label(p: int, poly, taken: list, height: float, min_height: float) -> Label:
    """``P<p+1>`` at the pole of inaccessibility (``shapely.ops.polylabel``, tolerance 0.1 mm) of the
    piece polygon (of its largest part when it has several)."""
    from shapely.ops import polylabel

    c = polylabel(poly if poly.geom_type == "Polygon" else max(poly.geoms, key=lambda g: g.area), tolerance=0.1)
    strokes, inside = place_label(f"P{p + 1}", poly, taken, [(lambda h, c=c: np.array([c.x, c.y]), 0.0)],
                                  height, min_height)
    return Label(text=f"P{p + 1}", piece=p, seam=None, strokes=strokes, at=np.array([c.x, c.y]), inside=inside)


def seam_label_candidates(pts: np.ndarray) -> list:
    """Candidates ``(centre(h), angle)`` for an ID along the chain ``pts`` (piece on the left): every
    edge, the one at half the chain's length first, centred ``0.5 h + 0.6 h`` and ``0.5 h + 1.6 h``
    inside, the text along the edge (:func:`readable_angle`)."""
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
                          readable_angle(np.arctan2(t[1], t[0]))))
    return cands


def seam_label(seam: int, piece, rows: list, poly, taken: list, height: float, min_height: float) -> Label:
    """The ID of ``seam`` on one side (``rows`` of ``piece``), at most ``height`` high and at most half
    the run's length (at least ``min_height``); anchored at the mean of its stroke points."""
    pts = chain_points(piece, rows)
    L = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    h = min(height, max(min_height, 0.5 * L))
    strokes, inside = place_label(str(seam), poly, taken, seam_label_candidates(pts), h, min_height)
    at = np.mean(np.vstack(strokes), axis=0) if strokes else pts[0]
    return Label(text=str(seam), piece=piece.index, seam=seam, strokes=strokes, at=at, inside=inside)


def piece_and_seam_labels(pieces, polys: list, runs: list, height: float, min_height: float = 0.8) -> list[Label]:
    """Every label: the piece numbers (cap height ``height``) first, so they reserve their boxes, then
    the seam IDs (3/4 of it) of the :func:`labelled_runs`, on both partners."""
    taken: list[list] = [[] for _ in pieces]     # label boxes placed so far, per piece (piece-local)
    out = [piece_label(p, polys[p], taken[p], height, min_height) for p in range(len(pieces))]
    for r in labelled_runs(runs, pieces):
        for p, rows in r["sides"]:
            out.append(seam_label(r["seam"], pieces[p], rows, polys[p], taken[p], 0.75 * height, min_height))
    return out
