"""Small-angle repair between the steps of the developable flow (thesis §7.3.1, Figure 7.14).

The flow of chapter 7 moves vertices only; left alone it produces needles (one tiny corner, a
short edge) and caps (one corner near π, two tiny corners) that stall the line search and are
useless downstream (flattening, spline fitting).  The thesis fixes them by remeshing after each
step: triangles with *two* small angles get an edge flip, triangles with *one* small angle an
edge collapse (Figure 7.14).  The configured minimum angle is the contract:

* a cap flips its longest edge; a needle collapses its shortest edge (to the midpoint, or to the
  endpoint that keeps the result best when the midpoint is not valid);
* when the preferred operation is invalid the other one is tried, then the removal of a valence-3
  interior vertex of the triangle (its three faces become one), then the remaining edges, and last
  a move of one of its interior vertices towards the centre of its one-ring (where the mesh folds
  back on itself, e.g. a scan's thin fin, every flip and collapse can break manifoldness);
* every operation must keep the mesh manifold, consistently oriented, of the same genus and
  boundary-loop count, must not invert or degenerate a face, must not fold two faces onto each
  other (:data:`FOLD_DEG`) where they were not, and must raise the minimum angle of the faces it
  touches (so flips and collapses cannot cycle);
* passes repeat until no angle is below the threshold or a pass finds no valid operation.

Cost model: the function is called after *every* optimisation step, so the common case — no
angle below the threshold — is one vectorised test
(:func:`~pipeline.geometry.core.quantities.any_angle_below`) and returns the input arrays
themselves.  Only when something is bad is topology built, once per pass (a vertex→face CSR,
boundary loops).
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.core.topology import as_faces, boundary_loops, vertex_incidence
from pipeline.geometry.core.quantities import (any_angle_below, corner_angles, face_normals_unnormalized,
                                               triangle_corner_angles, triangle_normals_unnormalized)
from pipeline.geometry.remeshing.edits import drop_unreferenced

__all__ = ["repair_small_angles", "small_angle_faces", "repair_carrying_fields"]

# two faces across an edge whose normals turn by more than this are folded onto each other (the
# develop stage's ``folded_edges`` metric uses the same angle); no repair may add such a pair
FOLD_DEG = 150.0
_COS_FOLD = float(np.cos(np.radians(FOLD_DEG)))


def folded_pairs(F: np.ndarray, N: np.ndarray) -> int:
    """Number of edge-adjacent face pairs of the small face set ``F (k,3)`` whose (unnormalised)
    normals ``N (k,3)`` turn by more than :data:`FOLD_DEG`: ``N_i·N_j < cos(FOLD_DEG) |N_i| |N_j|``."""
    E = np.sort(np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    face = np.repeat(np.arange(len(F)), 3)
    order = np.lexsort((E[:, 1], E[:, 0]))
    E, face = E[order], face[order]
    pair = np.flatnonzero((E[1:] == E[:-1]).all(axis=1))
    i, j = face[pair], face[pair + 1]
    dot = np.einsum("ij,ij->i", N[i], N[j])
    return int(np.count_nonzero(dot < _COS_FOLD * np.linalg.norm(N[i], axis=1) * np.linalg.norm(N[j], axis=1)))


def small_angle_faces(V, F, min_angle_deg: float) -> np.ndarray:
    """Indices of the faces with a corner angle below ``min_angle_deg`` (degrees)."""
    th = corner_angles(V, F)
    return np.flatnonzero((th < np.radians(min_angle_deg)).any(axis=1))


def repair_small_angles(V, F, min_angle_deg: float, *, max_normal_change_deg: float = 60.0,
                        max_passes: int = 64, stats: dict | None = None):
    """Flip / collapse away corner angles below ``min_angle_deg`` (thesis §7.3.1, Fig. 7.14).

    Inputs: ``V (n,3) float64``, manifold, consistently oriented ``F (m,3) int64``, the minimum
    corner angle in degrees.  An operation is rejected if it turns a face's normal by more than
    ``max_normal_change_deg``: for a collapse, each surviving face against its own old normal,
    and no face may point away from the area-weighted normal of the one-ring; for a valence-3
    removal and a flip, each new face against the area-weighted normal of the faces it
    replaces (so that a cap's unreliable normal does not count).  This is the "not inverted"
    rule, tightened so that a fix cannot fold the surface.  The one-ring rule is dropped for a
    face where no operation passes it (counted in ``stats["relaxed"]``): in an already folded
    neighbourhood it blocks everything.

    ``stats``, if a dict, receives counts: ``flips``, ``collapses``, ``removals`` (valence-3
    vertices), ``moves`` (vertices moved towards their one-ring's centre), ``relaxed``, ``passes``,
    ``remaining`` (faces still below the threshold — 0 unless no valid operation was left, e.g. an
    isolated bad triangle) and ``min_angle_deg`` (at the end; only when something was below the
    threshold).

    Outputs ``(V_new, F_new, changed)``.  If no angle is below the threshold the *input arrays
    themselves* (after ``np.asarray`` to ``float64`` / ``int64``, a no-op for such input) are
    returned with ``changed = False`` (one vectorised angle test).  Also
    ``changed = False`` (and the input arrays) when no valid operation exists.  Otherwise
    compacted arrays (unreferenced vertices dropped, indices remapped, order of surviving
    vertices and faces preserved) and ``changed = True``; vertex indices change, so a caller
    holding per-vertex state (L-BFGS memory, a copy of the input) must reset or remap it.
    """
    if not 0.0 <= min_angle_deg < 60.0:
        raise ValueError(f"min_angle_deg must lie in [0, 60) (no triangle has all angles above "
                         f"60°), got {min_angle_deg}; set a smaller minimum angle.")
    V = np.asarray(V, dtype=np.float64)
    F = as_faces(F) if not (isinstance(F, np.ndarray) and F.dtype == np.int64) else F
    thr = float(np.radians(min_angle_deg))
    if stats is not None:
        stats.update(flips=0, collapses=0, removals=0, moves=0, relaxed=0, passes=0, remaining=0)
    if not any_angle_below(V, F, thr):  # the per-step no-op path
        return V, F, False
    theta = corner_angles(V, F)
    if not theta.min() < thr:  # rounding disagreement at the threshold: nothing to do
        return V, F, False

    Vw, Fw = V.copy(), F.copy()
    counts = {"flips": 0, "collapses": 0, "removals": 0, "moves": 0, "relaxed": 0, "passes": 0}
    changed = False
    for _ in range(max_passes):
        fmin = theta.min(axis=1)
        bad = np.flatnonzero(fmin < thr)
        if bad.size == 0:
            break
        counts["passes"] += 1
        p = _Pass(Vw, Fw, theta, thr, np.cos(np.radians(max_normal_change_deg)))
        # A sequential loop over the bad faces, worst first: a flow step leaves a handful of
        # them, each fix is a data-dependent local decision (which op, which position, is it
        # valid) on a one-ring of ~10 faces, and fixes sharing a vertex must see each other's
        # result.  Every check inside is a small numpy op on that one-ring; the topology is
        # rebuilt once per pass, and a fix only proceeds if none of its vertices was touched
        # earlier in the same pass (so the pass-start topology is exact where it is read).
        for f in bad[np.argsort(fmin[bad], kind="stable")].tolist():
            p.fix(f)
        if p.n_ops == 0:
            break
        changed = True
        for k in counts:
            if k != "passes":
                counts[k] += p.counts[k]
        Fw = Fw[p.alive]
        theta = corner_angles(Vw, Fw)
    if not changed:
        if stats is not None:
            stats.update(counts, remaining=int((theta < thr).any(axis=1).sum()),
                         min_angle_deg=float(np.degrees(theta.min())))
        return V, F, False
    V_new, F_new, _ = drop_unreferenced(Vw, Fw)
    if stats is not None:
        stats.update(counts, remaining=int((theta < thr).any(axis=1).sum()),
                     min_angle_deg=float(np.degrees(theta.min())))
    return V_new, F_new, True


# ---------------------------------------------------------------------------------------------
# one pass over a batch of non-overlapping fixes
# ---------------------------------------------------------------------------------------------


class _Pass:
    """Pass-start topology plus the bookkeeping of the fixes applied during the pass.

    ``F`` is edited in place (collapses rename vertices and kill faces, flips rewrite two faces)
    and ``V`` gets the collapse positions.  ``locked`` marks every vertex of every face an
    operation read or wrote; an operation whose one-ring meets a locked vertex waits for the next
    pass.  Hence the vertex→face CSR and the boundary data, built once here, are exact wherever
    an admissible operation looks.  Boundary-loop lengths are the one global quantity and are
    updated as boundary edges collapse.
    """

    def __init__(self, V, F, theta, thr, cos_turn):
        self.V, self.F, self.theta, self.thr = V, F, theta, thr
        self.cos_strict = cos_turn
        self.cos_turn, self.star_check = cos_turn, True
        n, m = len(V), len(F)
        self.n = n
        self.ptr, self.vf = vertex_incidence(F, n)
        self.loop_id = np.full(n, -1, dtype=np.int64)
        loops = boundary_loops(F)
        for i, lp in enumerate(loops):  # one entry per boundary loop
            self.loop_id[lp] = i
        self.loop_len = [len(lp) for lp in loops]
        self.alive = np.ones(m, dtype=bool)
        self.locked = np.zeros(n, dtype=bool)
        self.n_ops = 0
        self.counts = {"flips": 0, "collapses": 0, "removals": 0, "moves": 0, "relaxed": 0}

    # small queries ----------------------------------------------------------------------------
    def faces_of(self, v: int) -> np.ndarray:
        return self.vf[self.ptr[v]:self.ptr[v + 1]]

    def is_boundary(self, v: int) -> bool:
        return self.loop_id[v] >= 0

    def edge_faces(self, a: int, b: int) -> np.ndarray:
        fa = self.faces_of(a)
        return fa[(self.F[fa] == b).any(axis=1)]

    def faces_around(self, verts, region) -> np.ndarray:
        """The live faces at the vertices ``verts`` outside the face indices ``region``."""
        around = np.unique(np.concatenate([self.faces_of(int(v)) for v in verts]))
        around = np.setdiff1d(around, region)
        return around[self.alive[around]]

    def folds_among(self, faces: np.ndarray, normals: np.ndarray, outer: np.ndarray) -> int:
        """:func:`folded_pairs` of the faces ``faces (k,3)`` with normals ``normals`` and the current
        faces ``outer`` (indices) around them."""
        Fo = self.F[outer]
        return folded_pairs(np.concatenate([faces, Fo]),
                            np.concatenate([normals, face_normals_unnormalized(self.V, Fo)]))

    def folds_now(self, region: np.ndarray, outer: np.ndarray) -> int:
        """:meth:`folds_among` of the current faces ``region`` (indices) and ``outer``."""
        return self.folds_among(self.F[region], face_normals_unnormalized(self.V, self.F[region]), outer)

    # the per-face decision --------------------------------------------------------------------
    def fix(self, f: int) -> bool:
        if not self.alive[f]:
            return False
        t = self.F[f]
        if self.locked[t].any():
            return False  # its neighbourhood changed in this pass: look again in the next one
        th = self.theta[f]
        P = self.V[t]
        L = np.linalg.norm(P[[2, 0, 1]] - P[[1, 2, 0]], axis=1)  # edge opposite corner i
        edge = lambda i: (int(t[(i + 1) % 3]), int(t[(i + 2) % 3]))  # noqa: E731
        by_len = np.argsort(L, kind="stable")
        short, long_ = int(by_len[0]), int(by_len[2])
        flips = [("flip", edge(long_))] + [("flip", edge(i)) for i in by_len[::-1][1:]]
        cols = [("collapse", edge(short))] + [("collapse", edge(i)) for i in by_len[1:]]
        cap = int((th < self.thr).sum()) >= 2
        first = [flips[0], cols[0]] if cap else [cols[0], flips[0]]
        v3 = [("remove", (int(v), int(t[(k + 1) % 3]))) for k, v in enumerate(t)
              if not self.is_boundary(v) and len(self.faces_of(v)) == 3]
        # last resort, when the mesh around the face is too tangled for any flip or collapse (a
        # cap whose flip edge exists already, collapses that break the link condition): move one
        # of its interior vertices, the widest corner first, towards the centre of its one-ring
        moves = [("move", (int(t[k]), -1)) for k in np.argsort(-th, kind="stable")
                 if not self.is_boundary(int(t[k]))]
        # all normal rules first; if nothing passes (e.g. an already folded neighbourhood, where
        # the one-ring normal means little) drop the one-ring rule, keep the per-face turn limit
        for self.cos_turn, self.star_check in ((self.cos_strict, True), (self.cos_strict, False)):
            for kind, (a, b) in first + v3 + cols[1:] + flips[1:] + moves:
                if kind == "flip" and not self.star_check:
                    continue  # flips have no one-ring rule: nothing new to try
                if kind == "flip":
                    ok = self.try_flip(a, b)
                elif kind == "move":
                    ok = self.try_move(a)
                else:
                    ok = self.try_collapse(a, b, endpoint_only=(kind == "remove"))
                if ok:
                    self.n_ops += 1
                    key = {"flip": "flips", "collapse": "collapses", "remove": "removals", "move": "moves"}[kind]
                    self.counts[key] += 1
                    self.counts["relaxed"] += not self.star_check
                    return True
        return False

    # edge flip --------------------------------------------------------------------------------
    def try_flip(self, a: int, b: int) -> bool:
        """Flip interior edge ``ab`` if the two new triangles are valid and better."""
        fab = self.edge_faces(a, b)
        if len(fab) != 2:
            return False  # boundary edge
        f0, f1 = int(fab[0]), int(fab[1])
        t0, t1 = self.F[f0], self.F[f1]
        k = int(np.flatnonzero((t0 != a) & (t0 != b))[0])
        c, a0, b0 = int(t0[k]), int(t0[(k + 1) % 3]), int(t0[(k + 2) % 3])  # f0 runs a0 -> b0
        d = int(t1[(t1 != a) & (t1 != b)][0])
        if self.locked[[a0, b0, c, d]].any() or c == d:
            return False
        kd = int(np.flatnonzero(t1 == d)[0])
        if int(t1[(kd + 1) % 3]) != b0:
            return False  # f1 does not run b0 -> a0: inconsistent input, leave it
        if (self.F[self.faces_of(c)] == d).any():
            return False  # edge cd exists already
        new = np.array([[a0, d, c], [d, b0, c]], dtype=np.int64)
        P = self.V[new]
        N = triangle_normals_unnormalized(*P.swapaxes(0, 1))
        Nold = face_normals_unnormalized(self.V, self.F[[f0, f1]]).sum(axis=0)
        scale = max(float(np.max(np.sum((P[:, [1, 2, 0]] - P) ** 2, axis=2))), 1e-300)
        nn = np.linalg.norm(N, axis=1)
        if np.any(nn <= 1e-12 * scale) or np.any(N @ Nold <= self.cos_turn * nn *
                                                  np.linalg.norm(Nold)):
            return False  # degenerate, inverted or turned too far
        if triangle_corner_angles(*P.swapaxes(0, 1)).min() <= self.theta[[f0, f1]].min():
            return False  # must improve the minimum angle
        outer = self.faces_around((a0, b0, c, d), fab)
        if self.folds_among(new, N, outer) > self.folds_now(fab, outer):
            return False  # folds two faces onto each other
        self.F[f0], self.F[f1] = new[0], new[1]
        self.locked[[a0, b0, c, d]] = True
        return True

    # vertex move ------------------------------------------------------------------------------
    def try_move(self, v: int) -> bool:
        """Move interior vertex ``v`` to ``(1 − λ) x_v + λ c``, ``c`` the centroid of its one-ring
        vertices, for the first λ of 1, 1/2, 1/4, 1/8 that leaves its star valid and better: no face
        degenerate, turned by more than the limit against its old normal (faces with a corner below
        the threshold, whose normal means little, against the star's area-weighted normal under
        the one-ring rule), no more folds between the faces above the threshold and (under the
        one-ring rule) no more folds in all, a larger minimum angle over the star, and no face that
        was above the threshold brought below it."""
        star = self.faces_of(v)
        star = star[self.alive[star]]
        Fs = self.F[star]
        if self.locked[Fs.ravel()].any():
            return False
        ring = np.unique(Fs)
        c = self.V[ring[ring != v]].mean(axis=0)
        Nold = face_normals_unnormalized(self.V, Fs)
        nold = np.linalg.norm(Nold, axis=1)
        Nstar = Nold.sum(axis=0)
        reliable = self.theta[star].min(axis=1) >= self.thr
        old_min = float(self.theta[star].min())
        outer = self.faces_around(ring[ring != v], star)
        # folds between the faces above the threshold may not grow, nor (under the one-ring rule)
        # the folds of all faces; without it, a cap lying in a fold (its normal means nothing) may
        # fold against a neighbour once opened
        counted = [reliable] if not self.star_check else [reliable, np.ones(len(star), dtype=bool)]
        folds_before = [self.folds_now(star[c], outer) for c in counted]
        x0 = self.V[v].copy()
        for lam in (1.0, 0.5, 0.25, 0.125):
            self.V[v] = (1.0 - lam) * x0 + lam * c
            P = self.V[Fs]
            N = triangle_normals_unnormalized(*P.swapaxes(0, 1))
            nn = np.linalg.norm(N, axis=1)
            scale = max(float(np.max(np.sum((P[:, [1, 2, 0]] - P) ** 2, axis=2))), 1e-300)
            cos_old = np.einsum("ij,ij->i", N, Nold) / np.maximum(nn * nold, 1e-300)
            if (np.any(nn <= 1e-12 * scale) or np.any(reliable & (cos_old <= self.cos_turn))
                    or (self.star_check and np.any(N[~reliable] @ Nstar <= 0.0))):
                continue
            angles = triangle_corner_angles(*P.swapaxes(0, 1))
            if (float(angles.min()) > old_min and not np.any(angles[reliable] < self.thr)
                    and all(self.folds_among(Fs[c], N[c], outer) <= b for c, b in zip(counted, folds_before))):
                self.locked[ring] = True
                return True
        self.V[v] = x0
        return False

    # edge collapse ----------------------------------------------------------------------------
    def try_collapse(self, u: int, v: int, endpoint_only: bool = False) -> bool:
        """Collapse edge ``uv`` at the best valid position.

        Positions tried: the midpoint and both endpoints; only the boundary endpoint when exactly
        one endpoint is on the boundary (the boundary does not move inward); only ``v``'s position
        when ``endpoint_only`` (removal of a valence-3 vertex ``u``: its three faces become one).
        The surviving index is ``v`` for a removal, the boundary endpoint, or the smaller index.
        """
        # a survives, b disappears
        if endpoint_only or (self.is_boundary(v) and not self.is_boundary(u)):
            a, b = v, u
        elif self.is_boundary(u) and not self.is_boundary(v):
            a, b = u, v
        else:
            a, b = min(u, v), max(u, v)
        fa, fb = self.faces_of(a), self.faces_of(b)
        region = np.union1d(fa, fb)
        Fr = self.F[region]
        if self.locked[Fr.ravel()].any():
            return False
        has_a = (Fr == a).any(axis=1)
        has_b = (Fr == b).any(axis=1)
        shared = has_a & has_b
        ns = int(shared.sum())
        if ns == 0 or ns > 2:
            return False
        ba, bb = self.is_boundary(a), self.is_boundary(b)
        boundary_edge = ns == 1
        if ba and bb and not boundary_edge:
            return False  # would pinch the surface / merge two boundary loops
        if boundary_edge and self.loop_len[self.loop_id[a]] <= 3:
            return False  # never shrink a boundary loop below three edges
        # link condition: the common neighbours of a and b are exactly the opposite vertices
        common = np.intersect1d(Fr[has_a].ravel(), Fr[has_b].ravel())
        if len(common) != 2 + ns:
            return False
        keep = region[~shared]
        Fn = self.F[keep].copy()
        Fn[Fn == b] = a
        if len(Fn) == 0:
            return False
        if len({tuple(r) for r in np.sort(Fn, axis=1).tolist()}) < len(Fn):
            return False  # two faces on the same three vertices (e.g. a tetrahedron)
        if endpoint_only or ba != bb:
            positions = [self.V[a]]
        else:
            positions = [0.5 * (self.V[a] + self.V[b]), self.V[a], self.V[b]]
        Pold = self.V[Fn]
        Nold = face_normals_unnormalized(self.V, self.F[keep])
        Nstar = face_normals_unnormalized(self.V, Fr).sum(axis=0)  # area-weighted normal of the one-ring
        if endpoint_only:  # valence-3 removal: the one new face replaces all three
            Nold = np.broadcast_to(Nstar, Nold.shape)
        nold = np.linalg.norm(Nold, axis=1)
        is_a = Fn == a
        old_min = float(self.theta[region].min())
        outer = self.faces_around(np.setdiff1d(np.unique(Fn), [a]), region)   # they avoid a and b
        folds_before = self.folds_now(region, outer)
        best, best_min = None, old_min
        for x in positions:
            P = Pold.copy()
            P[is_a] = x
            N = triangle_normals_unnormalized(*P.swapaxes(0, 1))
            scale = max(float(np.max(np.sum((P[:, [1, 2, 0]] - P) ** 2, axis=2))), 1e-300)
            if np.any(np.linalg.norm(N, axis=1) <= 1e-12 * scale):
                continue  # degenerate face
            nn = np.linalg.norm(N, axis=1)
            if np.any((np.einsum("ij,ij->i", N, Nold) <= self.cos_turn * nn * nold)
                      & (nold > 1e-12 * scale)) or (self.star_check and np.any(N @ Nstar <= 0.0)):
                continue  # inverted (against itself or the one-ring) or turned too far
            amin = float(triangle_corner_angles(*P.swapaxes(0, 1)).min())
            if amin > best_min and self.folds_among(Fn, N, outer) <= folds_before:
                best, best_min = x, amin
        if best is None:
            return False
        # apply: b disappears, a takes the position; faces on edge ab die
        self.locked[Fr.ravel()] = True
        self.alive[region[shared]] = False
        self.F[keep] = Fn
        self.V[a] = best
        if boundary_edge:
            self.loop_len[self.loop_id[a]] -= 1
        return True


def repair_carrying_fields(V: np.ndarray, F: np.ndarray, min_angle_deg: float, *fields):
    """:func:`repair_small_angles` that carries per-vertex fields along: ``(V', F', changed,
    fields')``, each field (an ``(n, ...)`` array, or None) taking its value at the new vertex's
    nearest old vertex."""
    from scipy.spatial import cKDTree

    V2, F2, changed = repair_small_angles(V, F, min_angle_deg)
    if changed:
        near = cKDTree(V).query(V2)[1]
        fields = tuple(None if a is None else a[near] for a in fields)
    return V2, F2, changed, fields
