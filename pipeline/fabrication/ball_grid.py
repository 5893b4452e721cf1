"""Segments against bounding balls: which balls come within a reach of each segment (numba).

The balls' centres are binned in a uniform grid (CSR: cell → balls).  Each segment is walked in steps
of at most half a cell; at each step the block of cells that can hold a centre within ``reach +
rmax`` of the segment near that step is visited once per segment (a cell stamp), and each ball there
is kept when ``dist(centre, segment) − radius <= reach``.  Every (segment, ball) pair is produced once,
so the cost follows the number of pairs near each segment, not the samples times their neighbours.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.geometry.core.compiled import compiled

MAX_CELLS = 1 << 22   # the grid's cell count is capped (cells grow) so its tables stay small


class BallGrid:
    """Balls ``(centers (k,3), radii (k,))`` binned by centre in a uniform grid for queries at ``reach``:
    cells of ``reach`` + the largest radius (enlarged while the grid would have more than ``MAX_CELLS``
    cells)."""

    def __init__(self, centers: np.ndarray, radii: np.ndarray, reach: float):
        self.centers = np.ascontiguousarray(centers, dtype=float)
        self.radii = np.ascontiguousarray(radii, dtype=float)
        lo, hi = self.centers.min(axis=0), self.centers.max(axis=0)
        self.rmax = float(self.radii.max(initial=0.0))
        cell = max(float(reach) + self.rmax, 1e-12)
        while True:
            dims = np.floor((hi - lo) / cell).astype(np.int64) + 1
            if int(np.prod(dims)) <= MAX_CELLS:
                break
            cell *= 2.0
        ijk = np.floor((self.centers - lo) / cell).astype(np.int64)
        cid = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
        order = np.argsort(cid, kind="stable")
        self.items = order.astype(np.int64)
        self.ptr = np.searchsorted(cid[order], np.arange(int(np.prod(dims)) + 1)).astype(np.int64)
        self.origin, self.cell, self.dims = lo, cell, dims

    def near(self, P0: np.ndarray, P1: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
        """``(segment, ball)`` index pairs (grouped by segment, balls ascending within a segment) of the
        balls with ``dist(centre, [P0[i], P1[i]]) − radius <= reach``."""
        return _near(np.ascontiguousarray(P0, dtype=float), np.ascontiguousarray(P1, dtype=float), float(reach),
                     self.centers, self.radii, self.rmax, self.origin, self.cell, self.dims, self.ptr, self.items)


@compiled
def _near(P0, P1, reach, C, R, rmax, origin, cell, dims, ptr, items):
    n = P0.shape[0]
    cap = max(1024, 16 * n)
    out_s = np.empty(cap, np.int64)
    out_b = np.empty(cap, np.int64)
    count = 0
    stamp = np.full(dims[0] * dims[1] * dims[2], -1, np.int64)
    found = np.empty(64, np.int64)
    step = 0.5 * cell
    for s in range(n):
        d0, d1, d2 = P1[s, 0] - P0[s, 0], P1[s, 1] - P0[s, 1], P1[s, 2] - P0[s, 2]
        dd = d0 * d0 + d1 * d1 + d2 * d2
        L = math.sqrt(dd)
        steps = int(math.ceil(L / step)) + 1
        pad = reach + rmax + 0.5 * step        # a centre within reach + rmax of the segment lies within
        nf = 0                                 # pad of one of the step points
        for k in range(steps):
            t = k / (steps - 1) if steps > 1 else 0.0
            lo0 = int(math.floor((P0[s, 0] + t * d0 - pad - origin[0]) / cell))
            lo1 = int(math.floor((P0[s, 1] + t * d1 - pad - origin[1]) / cell))
            lo2 = int(math.floor((P0[s, 2] + t * d2 - pad - origin[2]) / cell))
            hi0 = int(math.floor((P0[s, 0] + t * d0 + pad - origin[0]) / cell))
            hi1 = int(math.floor((P0[s, 1] + t * d1 + pad - origin[1]) / cell))
            hi2 = int(math.floor((P0[s, 2] + t * d2 + pad - origin[2]) / cell))
            for a in range(max(lo0, 0), min(hi0, dims[0] - 1) + 1):
                for b in range(max(lo1, 0), min(hi1, dims[1] - 1) + 1):
                    for c in range(max(lo2, 0), min(hi2, dims[2] - 1) + 1):
                        cid = (a * dims[1] + b) * dims[2] + c
                        if stamp[cid] == s:
                            continue
                        stamp[cid] = s
                        for q in range(ptr[cid], ptr[cid + 1]):
                            i = items[q]
                            # distance from the centre to the segment, minus the radius
                            e0, e1, e2 = C[i, 0] - P0[s, 0], C[i, 1] - P0[s, 1], C[i, 2] - P0[s, 2]
                            u = (e0 * d0 + e1 * d1 + e2 * d2) / dd if dd > 0 else 0.0
                            u = min(max(u, 0.0), 1.0)
                            f0, f1, f2 = e0 - u * d0, e1 - u * d1, e2 - u * d2
                            if math.sqrt(f0 * f0 + f1 * f1 + f2 * f2) - R[i] <= reach:
                                if nf == found.shape[0]:
                                    bigger = np.empty(2 * nf, np.int64)
                                    bigger[:nf] = found
                                    found = bigger
                                found[nf] = i
                                nf += 1
        if count + nf > cap:
            cap = max(2 * cap, count + nf)
            s2, b2 = np.empty(cap, np.int64), np.empty(cap, np.int64)
            s2[:count], b2[:count] = out_s[:count], out_b[:count]
            out_s, out_b = s2, b2
        part = np.sort(found[:nf])
        for q in range(nf):
            out_s[count + q] = s
            out_b[count + q] = part[q]
        count += nf
    return out_s[:count].copy(), out_b[:count].copy()
