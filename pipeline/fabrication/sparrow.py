"""Strip packing with sparrow, through its Python package ``spyrrow`` (optional at run time).

sparrow packs polygons into a strip of fixed height and minimal width (jagua-rs collision detection,
exploration then compression). :func:`strip_pack` places the given parts that way and returns each
part's turn and translation in the strip's coordinates. The part shape given to sparrow is the outer
contour of its footprint (the convex hull when a footprint has several parts): sparrow does not nest
parts in holes, and the shape only grows, so a layout valid for it is valid for the real outline.

Reproducible: sparrow runs on one worker with a fixed ``seed`` and a budget of candidate placements
(``evaluations``), which gives the same layout on any machine as long as the time cap ``seconds`` is not
reached first (:attr:`StripResult.capped` says when it was).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient


@dataclass(frozen=True)
class SparrowBudget:
    """Per sparrow solve: ``evaluations`` candidate placements, a time cap of ``seconds``, the ``seed``."""

    evaluations: int = 300_000
    seconds: int = 60
    seed: int = 0


@dataclass(frozen=True)
class StripResult:
    """``width`` of the strip used, ``poses`` {part: (angle rad, tx, ty)} (turn about the part's origin,
    then the translation), ``seconds`` spent and whether the time cap stopped the solve (``capped``)."""

    width: float
    poses: dict
    seconds: float
    capped: bool


def available() -> bool:
    """Whether the ``spyrrow`` package can be imported."""
    try:
        import spyrrow  # noqa: F401
    except ImportError:
        return False
    return True


def sparrow_shape(poly) -> list[tuple[float, float]]:
    """The contour handed to sparrow for a footprint (module docstring): counter-clockwise, without the
    repeated closing point."""
    g = poly if isinstance(poly, Polygon) else poly.convex_hull
    g = orient(Polygon(g.exterior), 1.0)
    return [(float(x), float(y)) for x, y in np.asarray(g.exterior.coords)[:-1]]


def strip_pack(parts: list, ids: list[int], strip_height: float, gap: float, angles: dict,
               budget: SparrowBudget) -> StripResult:
    """Pack ``parts[i]`` for ``i`` in ``ids`` into a strip ``strip_height`` high, at least ``gap`` apart
    (plus 0.1 % so the exact check of the layout passes), each turned by one of ``angles[i]`` (radians),
    or by any angle where ``angles[i]`` is None. Raises ImportError without spyrrow, RuntimeError/ValueError
    when sparrow fails."""
    import spyrrow

    items = [spyrrow.Item(str(i), sparrow_shape(parts[i]), demand=1,
                          allowed_orientations=None if angles[i] is None else [float(np.degrees(a)) for a in angles[i]])
             for i in ids]
    instance = spyrrow.StripPackingInstance("sheets", float(strip_height), items)
    config = spyrrow.StripPackingConfig(total_computation_time=int(budget.seconds), seed=int(budget.seed),
                                        num_workers=1, max_evaluations=int(budget.evaluations),
                                        min_items_separation=float(gap) * 1.001 + 1e-6)
    t0 = time.perf_counter()
    solution = instance.solve(config)
    dt = time.perf_counter() - t0
    poses = {int(p.id): (float(np.radians(p.rotation)) % (2 * np.pi), float(p.translation[0]), float(p.translation[1]))
             for p in solution.placed_items}
    return StripResult(width=float(solution.width), poses=poses, seconds=dt, capped=dt >= 0.98 * budget.seconds)
