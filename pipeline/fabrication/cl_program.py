"""The flank-milling CL program: collision-free cutting runs, their order, and the moves linking them.

Input: the tool positions of all patches (:func:`pipeline.fabrication.toolpath.toolpath_table`, patch
after patch, in rail order) and which of them cannot be cut (:mod:`pipeline.fabrication.collision`).
A *run* is a maximal sequence of at least two consecutive cuttable positions of one patch
(:func:`cutting_runs`); only runs are cut.  Runs are ordered greedily, each time the nearest entry to
where the tool left (:func:`greedy_run_order`).  Every run is reached and left through a clearance
sphere around the part (:func:`clearance_sphere`: centre ``c`` the bounding-box centre, radius ``R``
the farthest vertex plus the clearance): the tool moves along a straight line from the run's end
until the middle of the cutter is on the sphere of radius ``R + L_max / 2`` (``L_max`` the longest
cutter segment), so the whole cutter is outside the sphere of radius ``R`` whatever its axis, and
travels between runs along great-circle arcs of that sphere, in steps whose chords stay within
``clearance / 2`` of it (:func:`arc_points`).  That line is the surface normal unless the model enters
the cutter on the way; then the normal tilted towards the spindle or the tip, or the tool axis
(:func:`escape_directions`); a run end with no clear way out is not cut and the run shortened
(:func:`reachable_runs`).  Per run:

    link (rapid, along the sphere, one row per arc step) -> down (rapid, along the way in, to the
    approach point ``approach`` mm off the surface) -> approach (feed, to the first position) ->
    cut (feed, the run's positions) -> retract (feed, ``approach`` mm along the way out) -> up (rapid,
    along it, back to the sphere)

Unlike a clearance plane above the part, this reaches surfaces facing down or sideways without
running through the part; the moves in and out are checked against the model
(:func:`program_penetration`), the links are outside its bounding sphere by construction.

CL file formats (:func:`write_cl_csv`, :func:`write_cl_apt`; both UNVERIFIED for any specific
machine — simulate and post-process before cutting):

* CSV: comment lines start with ``#`` (units, cutter, clearance sphere, feed), then the header
  ``move,patch,ruling,u,x,y,z,i,j,k,penetration_mm`` and one row per move end point in program order:
  ``move`` one of ``link, down, approach, cut, retract, up``; ``patch`` the run's patch; ``ruling`` and
  ``u`` the ruling and surface parameter of a cut position (-1 on the other moves); ``x,y,z`` the tool
  tip (mm); ``i,j,k`` the unit tool axis, tip towards spindle (along the ruling); ``penetration_mm``
  how deep the model enters the cutter there (the largest over the move's samples for the other
  moves; 0 when clear).
* APT-CL: ``PARTNO``, ``UNITS/MM``, ``CUTTER/d``, ``MULTAX/ON``, then per run a comment, ``RAPID``
  before each rapid ``GOTO``, ``FEDRAT/f,MMPM`` before the feed moves, ``GOTO/x,y,z,i,j,k`` per move
  (the CSV's numbers), ``FINI``.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

MOVES = ("link", "down", "approach", "cut", "retract", "up")
RAPID_MOVES = ("link", "down", "up")
WARNING = "UNVERIFIED for any specific machine: simulate and post-process before cutting"


def cutting_runs(patch: np.ndarray, collides: np.ndarray, span_ok: np.ndarray | None = None) -> np.ndarray:
    """Runs ``(r, 2)`` of position indices ``[start, end)``: maximal sequences of at least two
    consecutive positions of one patch (``patch (t,)``, positions grouped by patch in rail order) none
    of which ``collides (t,)``, and (with ``span_ok (t−1,)``) no move between which is flagged."""
    ok = ~np.asarray(collides, bool)
    patch = np.asarray(patch)
    if not len(ok):
        return np.zeros((0, 2), np.int64)
    span = np.ones(len(ok) - 1, bool) if span_ok is None else np.asarray(span_ok, bool)
    brk = np.r_[True, (patch[1:] != patch[:-1]) | ~ok[1:] | ~ok[:-1] | ~span]      # a new run may start here
    start = np.flatnonzero(brk)
    end = np.r_[start[1:], len(ok)]
    keep = ok[start] & (end - start >= 2)
    return np.stack([start[keep], end[keep]], axis=1).astype(np.int64).reshape(-1, 2)


def millable_spans(patch: np.ndarray, collides: np.ndarray) -> np.ndarray:
    """Per span between consecutive positions ``j, j+1`` (``(t−1,)``): True when both belong to one
    patch and neither collides — the surface a cutting move between them mills."""
    patch, ok = np.asarray(patch), ~np.asarray(collides, bool)
    return (patch[1:] == patch[:-1]) & ok[1:] & ok[:-1]


def clearance_sphere(V: np.ndarray, clearance: float) -> tuple[np.ndarray, float]:
    """``(centre, radius)``: the centre of the bounding box of ``V (n,3)`` and the largest distance of a
    vertex from it plus ``clearance``."""
    V = np.asarray(V, float)
    c = 0.5 * (V.max(axis=0) + V.min(axis=0))
    return c, float(np.linalg.norm(V - c, axis=1).max()) + clearance


def normal_exit(p: np.ndarray, n: np.ndarray, offset: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Per row, the smallest ``s >= 0`` with ``|p + offset + s n − centre| >= radius`` (the point ``p +
    offset`` moved along the unit ``n`` onto the sphere; 0 when it is outside already):
    ``s = −b + sqrt(b² − (|q|² − radius²))``, ``q = p + offset − centre``, ``b = q · n``."""
    q = p + offset - centre
    b = np.einsum("ij,ij->i", q, n)
    disc = b * b - (np.einsum("ij,ij->i", q, q) - radius * radius)
    return np.maximum(-b + np.sqrt(np.maximum(disc, 0.0)), 0.0)


def access_spheres(V: np.ndarray, clearance: float, length: np.ndarray) -> tuple[np.ndarray, float, float]:
    """``(centre, R, R + L_max / 2)``: the :func:`clearance_sphere` and the sphere the cutter's middle
    travels on between runs (``L_max`` the longest of the cutter segments ``length``), so the whole
    cutter stays outside radius ``R`` whatever its axis."""
    centre, radius = clearance_sphere(V, clearance)
    return centre, radius, radius + 0.5 * float(np.max(length, initial=0.0))


def arc_points(a: np.ndarray, b: np.ndarray, centre: np.ndarray, radius: float, sag: float) -> np.ndarray:
    """Points ``(k,3)`` after ``a`` up to ``b`` (both at ``radius`` from ``centre``) along the shorter
    great-circle arc, spaced so every chord stays within ``sag`` of the sphere (step angle
    ``2 arccos(1 − sag / radius)``); ``b`` is the last point."""
    ua, ub = (a - centre) / radius, (b - centre) / radius
    cosang = float(np.clip(ua @ ub, -1.0, 1.0))
    ang = float(np.arccos(cosang))
    step = 2.0 * np.arccos(max(1.0 - sag / radius, -1.0))
    k = max(1, int(np.ceil(ang / step)))
    if cosang < -1.0 + 1e-12:   # antipodal: turn about any axis normal to ua
        w = np.cross(ua, [1.0, 0.0, 0.0] if abs(ua[0]) < 0.9 else [0.0, 1.0, 0.0])
        ub_dir = np.cross(w / np.linalg.norm(w), ua)
    else:
        ub_dir = ub - cosang * ua
        nrm = np.linalg.norm(ub_dir)
        ub_dir = ub_dir / nrm if nrm > 0 else ub_dir
    t = ang * np.arange(1, k + 1) / k
    out = centre + radius * (np.cos(t)[:, None] * ua + np.sin(t)[:, None] * ub_dir)
    out[-1] = b
    return out


def escape_candidates(normal: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """``(t, 5, 3)`` unit directions to try, in order, for leaving (and reaching) a tool position along a
    straight line: the tool-side normal, the normal tilted 45° towards the spindle and towards the tip
    (``n ± a``), then the tool axis towards the spindle and towards the tip."""
    n, a = np.asarray(normal, float), np.asarray(axis, float)
    c = np.stack([n, n + a, n - a, a, -a], axis=1)
    return c / np.maximum(np.linalg.norm(c, axis=2, keepdims=True), 1e-300)


def escape_path(tip: np.ndarray, axis: np.ndarray, length: np.ndarray, d: np.ndarray, centre: np.ndarray,
                r_mid: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Cutter tips along the straight way out of positions ``tip (k,3)`` along ``d (k,3)`` until the
    cutter's middle (``tip + length/2 · axis``) reaches the sphere of radius ``r_mid`` about
    ``centre`` (:func:`normal_exit`): ``(row (q,), tips (q,3))``, points at most ``spacing`` apart, the
    position itself left out (it was checked where it is cut)."""
    far = normal_exit(tip, d, 0.5 * length[:, None] * axis, centre, r_mid)
    n = np.maximum(1, np.ceil(far / spacing)).astype(np.int64)
    row = np.repeat(np.arange(len(tip)), n)
    s = (np.arange(len(row)) - np.repeat(np.cumsum(n) - n, n) + 1) / n[row]       # (0, 1] along each way
    return row, tip[row] + (s * far[row])[:, None] * d[row]


def escape_directions(runs: np.ndarray, tip: np.ndarray, axis: np.ndarray, length: np.ndarray, normal: np.ndarray,
                      V: np.ndarray, clearance: float, depth_of, tol: float, spacing: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """``(direction (t,3), stuck (t,) bool)``: for the first and last position of every run
    (:func:`cutting_runs`), the first of :func:`escape_candidates` along which the whole way out to the
    clearance sphere (:func:`clearance_sphere`, the cutter's middle at ``R + L_max / 2`` as in
    :func:`cl_program`; points ``spacing`` apart, :func:`escape_path`) keeps the model out of the cutter
    within ``tol`` (``depth_of(tips, axes, lengths)`` → depths); the other positions keep ``normal``.
    ``stuck`` marks run ends where no candidate is clear (they keep the normal)."""
    direction = np.asarray(normal, float).copy()
    stuck = np.zeros(len(direction), bool)
    if not len(runs):
        return direction, stuck
    centre, _, r_mid = access_spheres(V, clearance, length)
    ends = np.unique(np.concatenate([runs[:, 0], runs[:, 1] - 1]).astype(np.int64))
    cand = escape_candidates(normal[ends], axis[ends])
    todo = np.arange(len(ends))
    for c in range(cand.shape[1]):      # a few candidates, each for every end still without a way out
        if not len(todo):
            break
        q = ends[todo]
        row, pts = escape_path(tip[q], axis[q], length[q], cand[todo, c], centre, r_mid, spacing)
        worst = np.zeros(len(q))
        np.maximum.at(worst, row, depth_of(pts, axis[q][row], length[q][row]))
        clear = worst <= tol
        direction[q[clear]] = cand[todo[clear], c]
        todo = todo[~clear]
    stuck[ends[todo]] = True
    return direction, stuck


def reachable_runs(patch: np.ndarray, dropped: np.ndarray, span_ok: np.ndarray, tip: np.ndarray, axis: np.ndarray,
                   length: np.ndarray, normal: np.ndarray, V: np.ndarray, clearance: float, depth_of, tol: float,
                   spacing: float, rounds: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(runs, direction, unreachable)``: :func:`cutting_runs` of the positions not ``dropped`` whose
    ends all have a collision-free way out (:func:`escape_directions`): a run end without one is
    given up (``unreachable``, not cut) and the run shortened, at most ``rounds`` times (a run end
    still stuck then keeps the normal, and its moves are reported as colliding)."""
    unreachable = np.zeros(len(dropped), bool)
    for k in range(rounds):
        runs = cutting_runs(patch, dropped | unreachable, span_ok)
        direction, stuck = escape_directions(runs, tip, axis, length, normal, V, clearance, depth_of, tol, spacing)
        if not stuck.any() or k == rounds - 1:
            break
        unreachable |= stuck
    return runs, direction, unreachable


def greedy_run_order(entry: np.ndarray, exit_: np.ndarray) -> np.ndarray:
    """Order of runs: the first run first, then each time the remaining run whose ``entry (r,3)`` is
    nearest to the ``exit_ (r,3)`` of the run just cut (ties: the lower index)."""
    r = len(entry)
    order = np.zeros(r, np.int64)
    left = np.ones(r, bool)
    cur = 0
    for n in range(r):
        order[n] = cur
        left[cur] = False
        if not left.any():
            break
        d = np.where(left, np.linalg.norm(entry - exit_[cur], axis=1), np.inf)
        cur = int(np.argmin(d))
    return order[:r]


class CLProgram(NamedTuple):
    """The moves in program order: ``kind (n,)`` index into :data:`MOVES`, ``patch``, ``ruling`` and
    ``u`` (-1 off the cut), ``position`` (tool-position index of a cut, -1 otherwise), ``tip (n,3)``,
    ``axis (n,3)``, ``length (n,)`` (the cutter segment used for the checks), the ``runs`` in the order
    cut, and the clearance sphere (``centre``, ``radius``: the whole cutter outside it on the links)."""

    kind: np.ndarray
    patch: np.ndarray
    ruling: np.ndarray
    u: np.ndarray
    position: np.ndarray
    tip: np.ndarray
    axis: np.ndarray
    length: np.ndarray
    runs: np.ndarray
    centre: np.ndarray
    radius: float


def cl_program(runs: np.ndarray, cat: dict, normal: np.ndarray, V: np.ndarray, clearance: float,
               approach: float) -> CLProgram:
    """Moves for the ``runs`` (:func:`cutting_runs`) of the tool positions ``cat`` (columns ``tip``,
    ``axis``, ``length``, ``patch``, ``ruling``, ``u``; ``normal (t,3)`` the unit directions in and out,
    the tool-side normals or :func:`escape_directions`) on the model with vertices ``V``: the runs in
    :func:`greedy_run_order` of their approach and retract points, entered and left ``approach`` mm off
    the surface along that direction, reached along it from the clearance sphere
    (:func:`clearance_sphere` with ``clearance``) and linked along it (module docstring)."""
    tip, axis, L = np.asarray(cat["tip"], float), np.asarray(cat["axis"], float), np.asarray(cat["length"], float)
    centre, radius, r_mid = access_spheres(V, clearance, L)
    order = np.zeros(0, np.int64)
    if len(runs):
        first, last = runs[:, 0], runs[:, 1] - 1
        order = greedy_run_order(tip[first] + approach * normal[first], tip[last] + approach * normal[last])
    s, e = runs[order, 0].astype(np.int64), (runs[order, 1] - 1).astype(np.int64)
    a_in, a_out = tip[s] + approach * normal[s], tip[e] + approach * normal[e]
    off_in, off_out = 0.5 * L[s, None] * axis[s], 0.5 * L[e, None] * axis[e]
    far_in = a_in + normal_exit(a_in, normal[s], off_in, centre, r_mid)[:, None] * normal[s]
    far_out = a_out + normal_exit(a_out, normal[e], off_out, centre, r_mid)[:, None] * normal[e]
    rows = []   # (kind, source position, tip, axis): a few rows per run, runs are few (one loop over runs)
    for k in range(len(s)):
        if k == 0:
            rows.append((0, s[k], far_in[k], axis[s[k]]))
        else:   # along the sphere from the last run's exit to this entry, the cutter's middle on it
            m0, m1 = far_out[k - 1] + off_out[k - 1], far_in[k] + off_in[k]
            m0 = centre + r_mid * (m0 - centre) / np.linalg.norm(m0 - centre)
            m1 = centre + r_mid * (m1 - centre) / np.linalg.norm(m1 - centre)
            pts = arc_points(m0, m1, centre, r_mid, 0.5 * clearance)
            w = np.arange(1, len(pts) + 1)[:, None] / len(pts)
            ax = (1 - w) * axis[e[k - 1]] + w * axis[s[k]]
            ax /= np.maximum(np.linalg.norm(ax, axis=1, keepdims=True), 1e-300)
            ax[-1] = axis[s[k]]
            ln = (1 - w[:, 0]) * L[e[k - 1]] + w[:, 0] * L[s[k]]
            for p, a_, l_ in zip(pts, ax, ln):
                rows.append((0, s[k], p - 0.5 * l_ * a_, a_))
            rows[-1] = (0, s[k], far_in[k], axis[s[k]])
        rows.append((1, s[k], a_in[k], axis[s[k]]))
        rows.append((2, s[k], tip[s[k]], axis[s[k]]))
        rows += [(3, j, tip[j], axis[j]) for j in range(s[k], e[k] + 1)]
        rows.append((4, e[k], a_out[k], axis[e[k]]))
        rows.append((5, e[k], far_out[k], axis[e[k]]))
    kind = np.array([r[0] for r in rows], np.int64)
    src = np.array([r[1] for r in rows], np.int64)
    tips = np.array([r[2] for r in rows], float).reshape(-1, 3)
    axes = np.array([r[3] for r in rows], float).reshape(-1, 3)
    cut = kind == 3
    return CLProgram(kind=kind, patch=np.asarray(cat["patch"])[src].astype(np.int64),
                     ruling=np.where(cut, np.asarray(cat["ruling"])[src], -1).astype(np.int64),
                     u=np.where(cut, np.asarray(cat["u"])[src], -1.0), position=np.where(cut, src, -1),
                     tip=tips, axis=axes, length=L[src] if len(src) else np.zeros(0),
                     runs=runs[order].reshape(-1, 2), centre=centre, radius=radius)


def move_samples(prog: CLProgram, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cutter positions along every move but the cuts: ``(move row, tip, axis, length)``, points at most
    ``spacing`` apart from the previous move's end to this one's (the first row: at its end only), at
    this move's axis and length (the axis turns only along the links, which run outside the clearance
    sphere).  Cutters ``h = spacing`` apart along a move cover the swept volume up to a depth of
    ``r − sqrt(r² − h²/4)`` (``h²/8r``) at its sides: 0.03 r at ``h = r/2``."""
    rows = np.flatnonzero(prog.kind != 3)
    prev = np.where(rows > 0, rows - 1, rows)
    a, b = prog.tip[prev], prog.tip[rows]
    n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / spacing)).astype(np.int64)
    rep = np.repeat(np.arange(len(rows)), n)
    s = (np.arange(len(rep)) - np.repeat(np.cumsum(n) - n, n) + 1) / n[rep]      # (0, 1] along each move
    tip = a[rep] + s[:, None] * (b - a)[rep]
    row = rows[rep]
    return row, tip, prog.axis[row], prog.length[row]


def write_cl_csv(path: Path, prog: CLProgram, penetration: np.ndarray, radius: float, feed: float,
                 approach: float) -> None:
    """``toolpath.csv`` (format in the module docstring); ``penetration (n,)`` per move."""
    lines = [f"# devfab flank-milling CL data, {WARNING}",
             f"# units mm; cylindrical cutter radius {radius:.6g} mm; x,y,z = tool tip; i,j,k = unit tool axis "
             "tip->spindle",
             f"# clearance sphere centre {prog.centre[0]:.6f},{prog.centre[1]:.6f},{prog.centre[2]:.6f} radius "
             f"{prog.radius:.6f} (whole cutter outside it on link moves; reached along the normal); approach and "
             f"retract {approach:.6g} mm along the way in and out (the tool-side normal where it is clear); "
             f"feed {feed:.6g} mm/min on approach/cut/retract",
             "move,patch,ruling,u,x,y,z,i,j,k,penetration_mm"]
    for k, p, r, u, t, a, pen in zip(prog.kind, prog.patch, prog.ruling, prog.u, prog.tip, prog.axis, penetration):
        lines.append(f"{MOVES[k]},{p},{r},{u:.9f},{t[0]:.9f},{t[1]:.9f},{t[2]:.9f},{a[0]:.12f},{a[1]:.12f},"
                     f"{a[2]:.12f},{pen:.6f}")
    path.write_text("\n".join(lines) + "\n")


def write_cl_apt(path: Path, prog: CLProgram, radius: float, feed: float) -> None:
    """``toolpath.apt`` (APT-CL, format in the module docstring)."""
    out = [f"$$ devfab flank-milling CL data, {WARNING}", "PARTNO/DEVFAB", "UNITS/MM", f"CUTTER/{2 * radius:.6f}",
           "MULTAX/ON", f"$$ clearance sphere centre {prog.centre[0]:.6f},{prog.centre[1]:.6f},{prog.centre[2]:.6f}"
                        f" radius {prog.radius:.6f}"]
    last = -1
    for k, p, t, a in zip(prog.kind, prog.patch, prog.tip, prog.axis):
        if MOVES[k] == "link" and last != k:       # the first row of a run's link
            out.append(f"$$ patch {p}")
        last = k
        if MOVES[k] in RAPID_MOVES:
            out.append("RAPID")
        elif MOVES[k] == "approach":
            out.append(f"FEDRAT/{feed:.6f},MMPM")
        out.append(f"GOTO/{t[0]:.6f},{t[1]:.6f},{t[2]:.6f},{a[0]:.9f},{a[1]:.9f},{a[2]:.9f}")
    out.append("FINI")
    path.write_text("\n".join(out) + "\n")


def millable_areas(surface, u: np.ndarray, collides: np.ndarray, span_ok: np.ndarray | None = None
                   ) -> tuple[float, float]:
    """``(area, millable area)`` of a surface (a :class:`~pipeline.fabrication.ruled_surface.RuledPatch`)
    cut at its tool positions' parameters ``u (n,)``: the spans between consecutive positions, millable
    when neither end ``collides (n,)`` and (with ``span_ok (n−1,)``) the move is not flagged (the spans
    the cutting moves sweep)."""
    from pipeline.fabrication.ruled_surface import span_areas

    a = span_areas(surface, u)
    ok = ~np.asarray(collides[:-1], bool) & ~np.asarray(collides[1:], bool)
    if span_ok is not None:
        ok &= np.asarray(span_ok, bool)
    return float(a.sum()), float(a[ok].sum())


def program_penetration(prog: CLProgram, cut_depth: np.ndarray, radius: float, spheres) -> np.ndarray:
    """Per move of ``prog``: how deep the model (``spheres``, a
    :class:`~pipeline.fabrication.collision.TriangleSpheres`) enters the cutter of ``radius`` — the
    position's own depth ``cut_depth`` on cuts, the largest over :func:`move_samples` (``radius / 2``
    apart) along every other
    move (the links too, though they run outside the clearance sphere by construction)."""
    from pipeline.fabrication.collision import cutter_penetration

    out = np.zeros(len(prog.kind))
    cut = prog.position >= 0
    out[cut] = np.asarray(cut_depth)[prog.position[cut]]
    rows, tip, axis, length = move_samples(prog, 0.5 * radius)
    if len(rows):
        np.maximum.at(out, rows, cutter_penetration(tip, axis, length, radius, spheres).depth)
    return out
