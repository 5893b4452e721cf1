"""Sheet presets and nesting: place part footprints on as many sheets as needed.

Three nesters (:func:`sheet_layout`, config ``nesting.method``):

* ``spyrrow`` (the default): sheet after sheet, sparrow's strip packing (:mod:`pipeline.fabrication.sparrow`)
  of the parts left (turned by any angle, or by the placer's turns only), the strip as wide as the sheet's
  short usable side, cut after the first sheet
  length: the parts wholly inside it stay (whole, never split); the largest of the others are tried on the
  sheet by packing the strip again with each in turn (:func:`grown_page`, ``grow_solves`` runs at most);
  the sheet is topped up with the rest by the bottom-left placer (:func:`fill_sheet`); that sheet is kept
  when it holds more area than the bottom-left placer's own fill of the same sheet, else the latter is
  (:func:`sparrow_nest`);
* ``bottom_left``: ``nest``, a true-shape bottom-left placer (largest parts first; each part tries every
  allowed rotation at grid positions scanned bottom-up, left to right, on each open sheet; exact shapely
  tests against the placed parts grown by the gap);
* ``shelf``: bounding boxes in rows, correct by construction, wasteful.

Every layout is checked by ``validate`` (inside the margins, pairwise distance ≥ gap); when spyrrow is
missing or fails, or a layout does not validate, the next nester in that order is used. Parts too large
for a sheet (:func:`oversize_parts`) get a sheet of their own size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import Polygon, box

SHEET_PRESETS_MM = {  # portrait width × height
    "A4": (210.0, 297.0), "A3": (297.0, 420.0), "Letter": (215.9, 279.4), "Legal": (215.9, 355.6),
    "mat12x12": (304.8, 304.8), "mat12x24": (304.8, 609.6),
}


@dataclass(frozen=True)
class Placement:
    part: int
    sheet: int
    angle: float   # radians, rotation about the part's local origin, applied before the translation
    dx: float
    dy: float

    def apply(self, pts: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.angle), np.sin(self.angle)
        pts = np.asarray(pts, dtype=np.float64)
        return np.column_stack([c * pts[:, 0] - s * pts[:, 1] + self.dx, s * pts[:, 0] + c * pts[:, 1] + self.dy])


class OversizePart(ValueError):
    def __init__(self, part: int, size: tuple[float, float], usable: tuple[float, float]):
        self.part, self.size, self.usable = part, size, usable
        super().__init__(f"part {part} ({size[0]:.1f} × {size[1]:.1f} mm) does not fit the usable sheet area "
                         f"({usable[0]:.1f} × {usable[1]:.1f} mm)")


def rotated(poly: Polygon, angle: float) -> Polygon:
    """``poly`` turned by ``angle`` radians (counter-clockwise) about the origin: the rotation a
    :class:`Placement` applies before its translation."""
    return affinity.rotate(poly, angle, origin=(0, 0), use_radians=True)


def rotation_angles(poly: Polygon, rotation: bool, steps: int = 4) -> list[float]:
    """The turns (radians in [0, 2π), sorted, rounded to 12 decimals) the nester tries for ``poly``: 0 only
    without ``rotation``, else ``steps`` equal turns ``2πk/steps`` from 0 and from the angle of the
    minimum-area bounding rectangle's first edge (modulo one step)."""
    if not rotation:
        return [0.0]
    rect = np.asarray(poly.minimum_rotated_rectangle.exterior.coords)
    d = rect[1] - rect[0]
    step = 2 * np.pi / steps
    a0 = float(np.arctan2(d[1], d[0])) % step
    base = [0.0, a0] if a0 > 1e-9 else [0.0]
    return sorted({round((b + k * step) % (2 * np.pi), 12) for b in base for k in range(steps)})


def nest(parts: list[Polygon], width: float, height: float, margin: float, gap: float,
         rotation: bool = True, step: float | None = None, progress=None, rotations: int = 4) -> list[Placement]:
    """Bottom-left true-shape placement; raises OversizePart when a part fits no sheet."""
    W, H = width - 2 * margin, height - 2 * margin
    step = step or max(gap, min(W, H) / 80.0)
    order = sorted(range(len(parts)), key=lambda i: (-parts[i].area, i))
    sheets: list[list[Polygon]] = []      # placed parts grown by the gap, per sheet
    unions: dict[int, tuple] = {}         # sheet -> (parts in it, their prepared union)
    placements: dict[int, Placement] = {}
    for i in order:
        options = []
        for ang in rotation_angles(parts[i], rotation, rotations):
            g = rotated(parts[i], ang)
            x0, y0, x1, y1 = g.bounds
            if x1 - x0 <= W + 1e-9 and y1 - y0 <= H + 1e-9:
                options.append((ang, g, x0, y0, x1 - x0, y1 - y0))
        if not options:
            x0, y0, x1, y1 = parts[i].bounds
            raise OversizePart(i, (x1 - x0, y1 - y0), (W, H))
        best = None
        for s, placed in enumerate(sheets + [[]]):
            grown = _sheet_union(unions, s, placed)
            for ang, g, x0, y0, w, h in options:
                # only rows that could beat the best option so far (same result, less work)
                y_max = best[0][0] - h if best is not None and best[1] == s else np.inf
                found = _bottom_left(g, x0, y0, w, h, W, H, margin, step, grown, y_max)
                if found is not None:
                    key = (found[1] + h, found[0])
                    if best is None or key < best[0]:
                        best = (key, s, ang, found[0] - x0, found[1] - y0, g)
            if best is not None:
                break
        _, s, ang, dx, dy, g = best
        if s == len(sheets):
            sheets.append([])
        sheets[s].append(affinity.translate(g, dx, dy).buffer(gap, join_style="mitre", mitre_limit=10.0))
        placements[i] = Placement(i, s, ang, dx, dy)
        if progress is not None:
            progress()
    return [placements[i] for i in range(len(parts))]


def _sheet_union(unions: dict, s: int, placed: list):
    """The prepared union of the shapes ``placed`` on sheet ``s`` (None for none), cached in ``unions``
    until more shapes are placed there."""
    if not placed:
        return None
    if unions.get(s, (0, None))[0] != len(placed):
        u = shapely.unary_union(placed)
        shapely.prepare(u)
        unions[s] = (len(placed), u)
    return unions[s][1]


def fill_sheet(parts: list[Polygon], order: list[int], sheet: int, width: float, height: float, margin: float,
               gap: float, rotation: bool = True, rotations: int = 4, fixed: list[Polygon] = (),
               step: float | None = None, progress=None) -> list[Placement]:
    """Bottom-left placements on one sheet (index ``sheet``) of the parts ``order`` (tried in that order)
    that still fit beside the already placed shapes ``fixed`` (sheet coordinates); the others are left
    out. Same positions and rotations as :func:`nest` on a sheet."""
    W, H = width - 2 * margin, height - 2 * margin
    step = step or max(gap, min(W, H) / 80.0)
    grown = [g.buffer(gap, join_style="mitre", mitre_limit=10.0) for g in fixed]
    out = []
    union, union_of = None, 0           # the union of ``grown``, rebuilt only when a part was added
    for i in order:
        if grown and union_of != len(grown):
            union, union_of = shapely.unary_union(grown), len(grown)
            shapely.prepare(union)
        best = None
        for ang in rotation_angles(parts[i], rotation, rotations):
            g = rotated(parts[i], ang)
            x0, y0, x1, y1 = g.bounds
            w, h = x1 - x0, y1 - y0
            if w > W + 1e-9 or h > H + 1e-9:
                continue
            found = _bottom_left(g, x0, y0, w, h, W, H, margin, step, union, best[0][0] - h if best else np.inf)
            if found is not None and (best is None or (found[1] + h, found[0]) < best[0]):
                best = ((found[1] + h, found[0]), ang, found[0] - x0, found[1] - y0, g)
        if best is None:
            continue
        _, ang, dx, dy, g = best
        grown.append(affinity.translate(g, dx, dy).buffer(gap, join_style="mitre", mitre_limit=10.0))
        out.append(Placement(i, sheet, ang, dx, dy))
        if progress is not None:
            progress()
    return out


def strip_page(parts: list[Polygon], strip, ids: list[int], sheet: int, width: float, height: float,
               margin: float) -> list[Placement]:
    """The placements on sheet ``sheet`` of the parts ``ids`` of a sparrow strip (``strip``, a
    :class:`~pipeline.fabrication.sparrow.StripResult` packed across the short usable side) that lie
    wholly within the first sheet length of it: the strip turned a quarter (portrait sheet: strip x →
    sheet y) or not (landscape) and moved inside the margins."""
    W, H = width - 2 * margin, height - 2 * margin
    length = max(W, H)
    out = []
    for i in ids:
        ang, tx, ty = strip.poses[i]
        if rotated(parts[i], ang).bounds[2] + tx > length + 1e-9:
            continue
        if W <= H:    # turn (x, y) -> (-y, x), then shift: strip y in [0, W] -> sheet x, strip x -> sheet y
            out.append(Placement(i, sheet, (ang + np.pi / 2) % (2 * np.pi), margin + W - ty, margin + tx))
        else:
            out.append(Placement(i, sheet, ang, margin + tx, margin + ty))
    return out


def grown_page(parts: list[Polygon], page: list[Placement], remaining: list[int], sheet: int, width: float,
               height: float, margin: float, gap: float, angles: dict, budget, solves: int) -> tuple[list[Placement], list]:
    """``(placements, sparrow results)``: sheet ``sheet``'s strip page ``page`` with more of the
    ``remaining`` parts packed in.  The parts not on the page are tried largest first, at most ``solves``
    of them: the page's parts and the candidate are strip-packed again
    (:func:`~pipeline.fabrication.sparrow.strip_pack`), and the candidate stays when the whole strip is
    no longer than the sheet's usable length.  (A candidate that would take the parts' area past the
    usable area is skipped without a run, one sparrow cannot pack after a run.)  Cutting the first strip
    at the sheet's end leaves out every part that straddles it, often the largest; this puts them back
    when the sheet can hold them."""
    from pipeline.fabrication.sparrow import strip_pack

    W, H = width - 2 * margin, height - 2 * margin
    ids = [pl.part for pl in page]
    on_page = set(ids)
    left = sorted((i for i in remaining if i not in on_page), key=lambda i: (-parts[i].area, i))
    area = sum(parts[i].area for i in ids)
    best, runs = None, []
    for i in left:
        if len(runs) >= solves:
            break
        if area + parts[i].area > W * H:
            continue
        try:
            strip = strip_pack(parts, ids + [i], min(W, H), gap, angles, budget)
        except (RuntimeError, ValueError):     # the page alone still stands
            runs.append(None)
            continue
        runs.append(strip)
        if strip.width <= max(W, H) + 1e-9:
            ids.append(i)
            area += parts[i].area
            best = strip
    if best is None:
        return page, [r for r in runs if r is not None]
    return strip_page(parts, best, ids, sheet, width, height, margin), [r for r in runs if r is not None]


def sparrow_nest(parts: list[Polygon], width: float, height: float, margin: float, gap: float,
                 rotation: bool = True, rotations: int = 4, budget=None, progress=None,
                 free_rotation: bool = True, grow_solves: int = 0) -> tuple[list[Placement], dict]:
    """``(placements, info)``: the ``spyrrow`` nester of the module docstring, sheet after sheet; sparrow
    turns the parts by any angle (``rotation`` and ``free_rotation``) or by the placer's
    :func:`rotation_angles` only; with ``grow_solves`` each sheet's strip page is grown by up to that
    many more sparrow runs (:func:`grown_page`). ``info``: ``solves`` (sparrow runs), ``capped`` (runs
    the time cap stopped), ``sparrow_sheets`` (sheets where sparrow's page was kept),
    ``sparrow_seconds``. Raises ImportError without spyrrow."""
    from pipeline.fabrication.sparrow import SparrowBudget, available, strip_pack

    if not available():
        raise ImportError("spyrrow is not installed")
    budget = budget or SparrowBudget()
    W, H = width - 2 * margin, height - 2 * margin
    angles = {i: None if rotation and free_rotation else rotation_angles(g, rotation, rotations)
              for i, g in enumerate(parts)}
    remaining = sorted(range(len(parts)), key=lambda i: (-parts[i].area, i))
    info = {"solves": 0, "capped": 0, "sparrow_sheets": 0, "sparrow_seconds": 0.0}
    placements: list[Placement] = []
    sheet = 0
    while remaining:
        own = fill_sheet(parts, remaining, sheet, width, height, margin, gap, rotation, rotations)
        chosen = own
        if len(own) < len(remaining):
            strip = strip_pack(parts, remaining, min(W, H), gap, angles, budget)
            info["solves"] += 1
            info["capped"] += int(strip.capped)
            info["sparrow_seconds"] += strip.seconds
            page = strip_page(parts, strip, remaining, sheet, width, height, margin)
            if page and grow_solves:
                page, runs = grown_page(parts, page, remaining, sheet, width, height, margin, gap, angles, budget,
                                        grow_solves)
                info["solves"] += len(runs)
                info["capped"] += sum(int(r.capped) for r in runs)
                info["sparrow_seconds"] += sum(r.seconds for r in runs)
            if page:
                inside = {pl.part for pl in page}
                rest = [i for i in remaining if i not in inside]
                page += fill_sheet(parts, rest, sheet, width, height, margin, gap, rotation, rotations,
                                   fixed=placed(parts, page))
                if sum(parts[pl.part].area for pl in page) > sum(parts[pl.part].area for pl in own) * (1 + 1e-9):
                    chosen = page
                    info["sparrow_sheets"] += 1
        placements += chosen
        done = {pl.part for pl in chosen}
        remaining = [i for i in remaining if i not in done]
        sheet += 1
        if progress is not None:
            for _ in chosen:
                progress()
    by_part = {pl.part: pl for pl in placements}
    return [by_part[i] for i in range(len(parts))], info


def fit_ratio(poly: Polygon, usable: tuple[float, float], rotation: bool, steps: int) -> float:
    """The largest factor by which ``poly`` could grow and still fit the usable sheet area ``usable``
    (width, height) in one of its :func:`rotation_angles`: ``max_θ min(W / w_θ, H / h_θ)`` over the
    bounding box ``w_θ × h_θ`` of the turned part."""
    best = 0.0
    for ang in rotation_angles(poly, rotation, steps):
        x0, y0, x1, y1 = rotated(poly, ang).bounds
        best = max(best, min(usable[0] / max(x1 - x0, 1e-300), usable[1] / max(y1 - y0, 1e-300)))
    return best


def oversize_parts(parts: list[Polygon], width: float, height: float, margin: float, gap: float,
                   rotation: bool = True, rotations: int = 4) -> dict[int, tuple[float, float]]:
    """The parts that fit no sheet on their own (in any of their :func:`rotation_angles` with ``rotations``
    steps, the turns the oversize split tests too), with their unturned size: ``{part: (w, h)}`` in part
    order."""
    step = max(width - 2 * margin, height - 2 * margin)
    out = {}
    for p, g in enumerate(parts):
        try:
            nest([g], width, height, margin, gap, rotation, step=step, rotations=rotations)
        except OversizePart as err:
            out[p] = err.size
    return out


NESTERS = ("spyrrow", "bottom_left", "shelf")


def sheet_layout(parts: list[Polygon], oversize: dict, width: float, height: float, margin: float, gap: float,
                 rotation: bool = True, rotations: int = 4, progress=None, method: str = "bottom_left"):
    """``(placements {part: Placement}, sheet sizes, fallback)``: :func:`nested_layout` without its details
    (``fallback`` = 1 when another nester than ``method`` made the layout)."""
    place, sizes, info = nested_layout(parts, oversize, width, height, margin, gap, rotation, rotations, progress,
                                       method)
    return place, sizes, info["fallback"]


def nested_layout(parts: list[Polygon], oversize: dict, width: float, height: float, margin: float, gap: float,
                  rotation: bool = True, rotations: int = 4, progress=None, method: str = "spyrrow",
                  budget=None, free_rotation: bool = True, grow_solves: int = 0):
    """``(placements {part: Placement}, sheet sizes, info)``: the parts not in ``oversize`` nested on
    sheets ``width × height`` by ``method`` (one of :data:`NESTERS`; module docstring; ``budget`` a
    :class:`~pipeline.fabrication.sparrow.SparrowBudget`; ``free_rotation``: sparrow may turn parts by any
    angle, and ``grow_solves`` more sparrow runs may grow each sheet, see :func:`sparrow_nest`), falling
    back to the next nester when spyrrow is missing or fails or :func:`validate` finds a problem, then
    each oversize part on a sheet of its own,
    its bounds plus the margins. ``info``: ``nester`` (the one used), ``fallback`` (1 when it is not
    ``method``), ``reason`` (why the fallback, or ""), and sparrow's ``solves`` / ``capped`` /
    ``sparrow_sheets`` / ``sparrow_seconds``. Raises RuntimeError when no valid layout is found."""
    normal = [p for p in range(len(parts)) if p not in oversize]
    sub = [parts[p] for p in normal]
    info = {"nester": method, "fallback": 0, "reason": "", "solves": 0, "capped": 0, "sparrow_sheets": 0,
            "sparrow_seconds": 0.0}
    layout, problems = None, []
    for name in NESTERS[NESTERS.index(method):]:
        try:
            if not sub:
                layout = []
            elif name == "spyrrow":
                layout, extra = sparrow_nest(sub, width, height, margin, gap, rotation, rotations, budget, progress,
                                             free_rotation, grow_solves)
                info.update(extra)
            elif name == "bottom_left":
                layout = nest(sub, width, height, margin, gap, rotation, progress=progress, rotations=rotations)
            else:
                layout = shelf(sub, width, height, margin, gap, rotation)
        except (ImportError, RuntimeError, ValueError) as err:
            if isinstance(err, OversizePart):
                raise
            info["reason"] = info["reason"] or f"{name}: {err}"
            continue
        problems = validate(sub, layout, width, height, margin, gap)
        if not problems:
            info["nester"] = name
            break
        info["reason"] = info["reason"] or f"{name}: " + "; ".join(problems[:3])
        layout = None
    if layout is None:
        raise RuntimeError("sheets: no valid layout: " + "; ".join(problems[:3]))
    info["fallback"] = int(info["nester"] != method)
    place: dict[int, Placement] = {}
    sizes = [(width, height)] * (1 + max((pl.sheet for pl in layout), default=-1))
    for q, pl in zip(normal, layout):
        place[q] = Placement(q, pl.sheet, pl.angle, pl.dx, pl.dy)
    for p in range(len(parts)):
        if p in oversize:
            x0, y0, x1, y1 = parts[p].bounds
            place[p] = Placement(p, len(sizes), 0.0, margin - x0, margin - y0)
            sizes.append((x1 - x0 + 2 * margin, y1 - y0 + 2 * margin))
    return place, sizes, info


def _bottom_left(g, x0, y0, w, h, W, H, margin, step, grown, y_max=np.inf):
    """Lowest, then leftmost grid position (x, y ≤ y_max) where ``g`` (bounds x0, y0, width w, height
    h) misses the placed parts ``grown`` (their union, grown by the gap), or None."""
    xs = np.append(np.arange(margin, margin + W - w, step), margin + W - w)
    ys = np.append(np.arange(margin, margin + H - h, step), margin + H - h)
    ys = ys[ys <= y_max + 1e-12]
    if not len(ys):
        return None
    if grown is None:
        return float(xs[0]), float(ys[0])
    gb = grown.bounds
    probe = _probe_points(g)
    for y in ys:
        if y > gb[3]:
            return float(xs[0]), float(y)
        # a copy with a probe point in the placed parts intersects them for sure: only the others get
        # the exact polygon test (same answer, a fraction of the polygon copies and tests)
        px = (xs - x0)[:, None] + probe[None, :, 0]
        py = np.broadcast_to((y - y0) + probe[None, :, 1], px.shape)
        blocked = shapely.intersects_xy(grown, px.ravel(), py.ravel()).reshape(px.shape).any(axis=1)
        cand = np.flatnonzero(~blocked)
        if not len(cand):
            continue
        hit = shapely.intersects(grown, _translated_copies(g, xs[cand] - x0, y - y0))
        free = cand[~hit]
        if len(free):
            return float(xs[free[0]]), float(y)
    return None


def _probe_points(g, count: int = 8) -> np.ndarray:
    """``(≤ count+1, 2)`` points of the polygon ``g``: a point inside it and up to ``count`` vertices of
    its exterior spread along it. Every one lies in ``g``, so a translated copy of ``g`` whose probe
    point lies in another shape intersects that shape (the sufficient test of :func:`_bottom_left`)."""
    ring = np.asarray(g.exterior.coords)[:-1] if hasattr(g, "exterior") else shapely.get_coordinates(g)
    pick = ring[np.linspace(0, len(ring) - 1, min(count, len(ring))).astype(np.int64)]
    inner = np.asarray(g.representative_point().coords)
    return np.vstack([inner, pick])


def _translated_copies(g, dxs, dy):
    """Copies of ``g`` shifted by (dxs[i], dy), built in one vectorised coordinate transform."""
    m = shapely.get_num_coordinates(g)
    shift = np.column_stack([np.repeat(dxs, m), np.full(m * len(dxs), dy)])
    return shapely.transform(np.full(len(dxs), g, dtype=object), lambda c: c + shift)


def shelf(parts: list[Polygon], width: float, height: float, margin: float, gap: float,
          rotation: bool = True) -> list[Placement]:
    """Bounding boxes in rows (tallest first): valid by construction, wasteful."""
    W, H = width - 2 * margin, height - 2 * margin
    info = []
    for i, p in enumerate(parts):
        ang = 0.0
        x0, y0, x1, y1 = p.bounds
        if (x1 - x0 > W or y1 - y0 > H) or (rotation and x1 - x0 < y1 - y0 and y1 - y0 <= W):
            q = rotated(p, np.pi / 2)
            if q.bounds[2] - q.bounds[0] <= W and q.bounds[3] - q.bounds[1] <= H:
                ang, (x0, y0, x1, y1) = np.pi / 2, q.bounds
        if x1 - x0 > W + 1e-9 or y1 - y0 > H + 1e-9:
            raise OversizePart(i, (x1 - x0, y1 - y0), (W, H))
        info.append((i, ang, x0, y0, x1 - x0, y1 - y0))
    info.sort(key=lambda t: (-t[5], t[0]))
    out, sheet, x, y, row_h = {}, 0, 0.0, 0.0, 0.0
    for i, ang, x0, y0, w, h in info:
        if x + w > W + 1e-9:
            x, y, row_h = 0.0, y + row_h + gap, 0.0
        if y + h > H + 1e-9:
            sheet, x, y, row_h = sheet + 1, 0.0, 0.0, 0.0
        out[i] = Placement(i, sheet, ang, margin + x - x0, margin + y - y0)
        x += w + gap
        row_h = max(row_h, h)
    return [out[i] for i in range(len(parts))]


def placed(parts: list[Polygon], placements: list[Placement]) -> list[Polygon]:
    return [affinity.translate(rotated(parts[p.part], p.angle), p.dx, p.dy) for p in placements]


def validate(parts, placements, width, height, margin, gap, tol=1e-6) -> list[str]:
    """Problems with a layout (empty when it is valid): outside the margins, closer than the gap."""
    problems = []
    geoms = placed(parts, placements)
    inner = box(margin - tol, margin - tol, width - margin + tol, height - margin + tol)
    for p, g in zip(placements, geoms):
        if not inner.covers(g):
            problems.append(f"part {p.part} leaves the margins of sheet {p.sheet + 1}")
    tree = shapely.STRtree(geoms)
    for a, g in enumerate(geoms):
        for b in tree.query(g.buffer(gap)):
            if b > a and placements[a].sheet == placements[b].sheet and g.distance(geoms[b]) < gap - tol:
                problems.append(f"parts {a} and {b} are closer than the gap on sheet {placements[a].sheet + 1}")
    return problems
