"""The flank-milling CL program: collision-free cutting runs, their order, and the moves linking them.

Input: the tool positions of all patches (:func:`pipeline.fabrication.toolpath.toolpath_table`, patch
after patch, in rail order) and which of them collide with the model
(:mod:`pipeline.fabrication.collision`).  A *run* is a maximal sequence of at least two consecutive
collision-free positions of one patch (:func:`cutting_runs`); only runs are cut.  Runs are ordered
greedily, each time the nearest entry to where the tool left (:func:`greedy_run_order`).  Every run
is reached and left through the clearance height ``Z = z_top + clearance`` above the part
(:func:`clearance_tip_z`: the whole cutter segment, tip to ``tip + length · axis``, at or above
``Z``):

    link (rapid, at clearance, to above the approach point) -> down (rapid, to the approach point:
    ``approach`` mm off the surface along the tool-side normal) -> approach (feed, to the first
    position) -> cut (feed, the run's positions) -> retract (feed, ``approach`` mm off the surface)
    -> up (rapid, to clearance)

CL file formats (:func:`write_cl_csv`, :func:`write_cl_apt`; both UNVERIFIED for any specific
machine — simulate and post-process before cutting):

* CSV: comment lines start with ``#`` (units, cutter, clearance plane, feed), then the header
  ``move,patch,ruling,u,x,y,z,i,j,k,penetration_mm`` and one row per move end point in program order:
  ``move`` one of ``link, down, approach, cut, retract, up``; ``patch`` the run's patch; ``ruling`` and
  ``u`` the ruling and surface parameter of a cut position (-1 on the other moves); ``x,y,z`` the tool
  tip (mm); ``i,j,k`` the unit tool axis, tip towards spindle (along the ruling); ``penetration_mm``
  how deep the model enters the cutter there (the largest over the move's samples for the linking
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


def cutting_runs(patch: np.ndarray, collides: np.ndarray) -> np.ndarray:
    """Runs ``(r, 2)`` of position indices ``[start, end)``: maximal sequences of at least two
    consecutive positions of one patch (``patch (t,)``, positions grouped by patch in rail order) none
    of which ``collides (t,)``."""
    ok = ~np.asarray(collides, bool)
    patch = np.asarray(patch)
    if not len(ok):
        return np.zeros((0, 2), np.int64)
    brk = np.r_[True, (patch[1:] != patch[:-1]) | ~ok[1:] | ~ok[:-1]]      # a new run may start here
    start = np.flatnonzero(brk)
    end = np.r_[start[1:], len(ok)]
    keep = ok[start] & (end - start >= 2)
    return np.stack([start[keep], end[keep]], axis=1).astype(np.int64).reshape(-1, 2)


def millable_spans(patch: np.ndarray, collides: np.ndarray) -> np.ndarray:
    """Per span between consecutive positions ``j, j+1`` (``(t−1,)``): True when both belong to one
    patch and neither collides — the surface a cutting move between them mills."""
    patch, ok = np.asarray(patch), ~np.asarray(collides, bool)
    return (patch[1:] == patch[:-1]) & ok[1:] & ok[:-1]


def clearance_tip_z(axis: np.ndarray, length: np.ndarray, z_clear: float) -> np.ndarray:
    """Tip height that puts the whole cutter segment (tip to ``tip + length · axis``) at or above
    ``z_clear``: ``z_clear + max(0, −axis_z) · length``."""
    return z_clear + np.maximum(0.0, -np.asarray(axis)[:, 2]) * np.asarray(length)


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
    ``axis (n,3)``, ``length (n,)`` (the cutter segment used for the checks), the ``order`` of the runs
    cut, and the clearance plane ``z_clear``."""

    kind: np.ndarray
    patch: np.ndarray
    ruling: np.ndarray
    u: np.ndarray
    position: np.ndarray
    tip: np.ndarray
    axis: np.ndarray
    length: np.ndarray
    runs: np.ndarray
    z_clear: float


def cl_program(runs: np.ndarray, cat: dict, normal: np.ndarray, z_top: float, clearance: float,
               approach: float) -> CLProgram:
    """Moves for the ``runs`` (:func:`cutting_runs`) of the tool positions ``cat`` (columns ``tip``,
    ``axis``, ``length``, ``patch``, ``ruling``, ``u``; ``normal (t,3)`` the unit tool-side normals):
    the runs in :func:`greedy_run_order` of their approach and retract points, each one linked through
    the clearance plane ``z_top + clearance`` and entered / left ``approach`` mm off the surface along
    the normal (module docstring).  Between two runs the tool climbs to, crosses at and comes down from
    the higher of their two clearance heights, so the cutter is above the plane at both orientations."""
    tip, axis, L = cat["tip"], cat["axis"], cat["length"]
    z_clear = float(z_top + clearance)
    order = np.zeros(0, np.int64)
    if len(runs):
        first, last = runs[:, 0], runs[:, 1] - 1
        order = greedy_run_order(tip[first] + approach * normal[first], tip[last] + approach * normal[last])
    s, e = runs[order, 0], runs[order, 1] - 1
    a_in, a_out = tip[s] + approach * normal[s], tip[e] + approach * normal[e]
    z_in = np.maximum(a_in[:, 2], clearance_tip_z(axis[s], L[s], z_clear))
    z_out = np.maximum(a_out[:, 2], clearance_tip_z(axis[e], L[e], z_clear))
    z_link = np.maximum(z_in, np.r_[-np.inf, z_out[:-1]])                  # across from the last run
    z_up = np.maximum(z_out, np.r_[z_in[1:], -np.inf])
    # per run: link, down, approach, its cut positions, retract, up
    n = e - s + 1
    size = n + 5
    start = np.cumsum(size) - size
    total = int(size.sum())
    kind = np.full(total, 3, np.int64)
    pos = np.full(total, -1, np.int64)
    tips = np.zeros((total, 3))
    src = np.zeros(total, np.int64)                     # the position whose axis / length / patch a move takes
    for k in range(3):
        kind[start + k] = k
        src[start + k] = s
    kind[start + n + 3], kind[start + n + 4] = 4, 5
    src[start + n + 3], src[start + n + 4] = e, e
    run_of = np.repeat(np.arange(len(s)), n)
    cut_rows = np.repeat(start + 3, n) + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))
    pos[cut_rows] = src[cut_rows] = s[run_of] + (cut_rows - start[run_of] - 3)
    tips[cut_rows] = tip[pos[cut_rows]]
    tips[start] = np.c_[a_in[:, :2], z_link]
    tips[start + 1], tips[start + 2] = a_in, tip[s]
    tips[start + n + 3], tips[start + n + 4] = a_out, np.c_[a_out[:, :2], z_up]
    cut = pos >= 0
    return CLProgram(kind=kind, patch=np.asarray(cat["patch"])[src].astype(np.int64),
                     ruling=np.where(cut, np.asarray(cat["ruling"])[src], -1).astype(np.int64),
                     u=np.where(cut, np.asarray(cat["u"])[src], -1.0), position=pos, tip=tips, axis=axis[src],
                     length=L[src], runs=runs[order], z_clear=z_clear)


def move_samples(prog: CLProgram, per_move: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cutter positions along every non-cut move but the links (which run above the part): ``(move
    row, tip, axis, length)``, ``per_move`` points from the previous move's end to this one's, at this
    move's axis (the axis only turns on the links)."""
    rows = np.flatnonzero(np.isin(prog.kind, [1, 2, 4, 5]))
    rows = rows[rows > 0]
    s = np.linspace(0.0, 1.0, per_move + 1)[1:]
    a, b = prog.tip[rows - 1], prog.tip[rows]
    tip = (a[:, None, :] + s[None, :, None] * (b - a)[:, None, :]).reshape(-1, 3)
    rep = np.repeat(rows, per_move)
    return rep, tip, prog.axis[rep], prog.length[rep]


def write_cl_csv(path: Path, prog: CLProgram, penetration: np.ndarray, radius: float, feed: float,
                 approach: float) -> None:
    """``toolpath.csv`` (format in the module docstring); ``penetration (n,)`` per move."""
    lines = [f"# devfab flank-milling CL data, {WARNING}",
             f"# units mm; cylindrical cutter radius {radius:.6g} mm; x,y,z = tool tip; i,j,k = unit tool axis "
             "tip->spindle",
             f"# clearance plane z = {prog.z_clear:.6f} (whole cutter above it on link/up moves); approach and "
             f"retract {approach:.6g} mm along the tool-side normal; feed {feed:.6g} mm/min on approach/cut/retract",
             "move,patch,ruling,u,x,y,z,i,j,k,penetration_mm"]
    for k, p, r, u, t, a, pen in zip(prog.kind, prog.patch, prog.ruling, prog.u, prog.tip, prog.axis, penetration):
        lines.append(f"{MOVES[k]},{p},{r},{u:.9f},{t[0]:.9f},{t[1]:.9f},{t[2]:.9f},{a[0]:.12f},{a[1]:.12f},"
                     f"{a[2]:.12f},{pen:.6f}")
    path.write_text("\n".join(lines) + "\n")


def write_cl_apt(path: Path, prog: CLProgram, radius: float, feed: float) -> None:
    """``toolpath.apt`` (APT-CL, format in the module docstring)."""
    out = [f"$$ devfab flank-milling CL data, {WARNING}", "PARTNO/DEVFAB", "UNITS/MM", f"CUTTER/{2 * radius:.6f}",
           "MULTAX/ON", f"$$ clearance plane z = {prog.z_clear:.6f}"]
    for k, p, t, a in zip(prog.kind, prog.patch, prog.tip, prog.axis):
        if MOVES[k] == "link":
            out.append(f"$$ patch {p}")
        if MOVES[k] in RAPID_MOVES:
            out.append("RAPID")
        elif MOVES[k] == "approach":
            out.append(f"FEDRAT/{feed:.6f},MMPM")
        out.append(f"GOTO/{t[0]:.6f},{t[1]:.6f},{t[2]:.6f},{a[0]:.9f},{a[1]:.9f},{a[2]:.9f}")
    out.append("FINI")
    path.write_text("\n".join(out) + "\n")


def millable_areas(surface, u: np.ndarray, collides: np.ndarray) -> tuple[float, float]:
    """``(area, millable area)`` of a surface (a :class:`~pipeline.fabrication.ruled_surface.RuledPatch`)
    cut at its tool positions' parameters ``u (n,)``: the spans between consecutive positions, millable
    when neither end ``collides (n,)`` (the spans the cutting moves sweep)."""
    from pipeline.fabrication.ruled_surface import span_areas

    a = span_areas(surface, u)
    ok = ~np.asarray(collides[:-1], bool) & ~np.asarray(collides[1:], bool)
    return float(a.sum()), float(a[ok].sum())


def program_penetration(prog: CLProgram, cut_depth: np.ndarray, radius: float, spheres) -> np.ndarray:
    """Per move of ``prog``: how deep the model (``spheres``, a
    :class:`~pipeline.fabrication.collision.TriangleSpheres`) enters the cutter of ``radius`` — the
    position's own depth ``cut_depth`` on cuts, the largest over :func:`move_samples` along the down,
    approach, retract and up moves (0 on links, which run above the part)."""
    from pipeline.fabrication.collision import cutter_penetration

    out = np.zeros(len(prog.kind))
    cut = prog.position >= 0
    out[cut] = np.asarray(cut_depth)[prog.position[cut]]
    rows, tip, axis, length = move_samples(prog)
    if len(rows):
        np.maximum.at(out, rows, cutter_penetration(tip, axis, length, radius, spheres).depth)
    return out
