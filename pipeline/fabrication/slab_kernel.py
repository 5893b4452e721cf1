"""Compiled distance from a cutter's axis to a triangle inside the cutter's slab (numba).

For a (position, triangle) pair: the triangle is clipped to the slab ``0 <= (x − tip)·axis <= length``
and projected across the axis; the distance from the axis line to the clipped triangle is the distance
from the origin to that convex polygon — zero when the origin is inside, else its nearest edge.  Per
edge ``x_i x_j`` of the triangle the polygon gets the corner ``x_i`` if it lies in the slab, then the
edge's crossings of the two end planes in order along the edge.  :func:`pipeline.fabrication.collision
.cutter_penetration` evaluates this for tens of thousands of pairs per call; one pair at a time needs
no (pairs × 9 × 3) temporaries.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.geometry.core.compiled import compiled


@compiled
def pair_axis_distances(tip, axis, length, T, si, fi):
    """``(k,)``: the smallest distance from the axis line ``tip[si] + t axis[si]`` (unit ``axis``) to
    the points of triangle ``T[fi] (3,3)`` with ``0 <= t <= length[si]``; ``inf`` when the triangle
    misses the slab (module docstring)."""
    k = si.shape[0]
    out = np.empty(k)
    h = np.empty(3)
    q = np.empty((3, 3))
    Q = np.empty((9, 3))
    for r in range(k):
        p, f = si[r], fi[r]
        L = length[p]
        scale = 0.0
        for c in range(3):
            hc = 0.0
            for j in range(3):
                hc += (T[f, c, j] - tip[p, j]) * axis[p, j]
            h[c] = hc
            qq = 0.0
            for j in range(3):
                q[c, j] = T[f, c, j] - tip[p, j] - hc * axis[p, j]
                qq += q[c, j] * q[c, j]
            scale = max(scale, qq)
        n = 0
        for i in range(3):
            j2 = (i + 1) % 3
            if h[i] >= 0 and h[i] <= L:
                for j in range(3):
                    Q[n, j] = q[i, j]
                n += 1
            dh = h[j2] - h[i]
            if dh != 0:
                s0, s1 = -h[i] / dh, (L - h[i]) / dh
                lo, hi = min(s0, s1), max(s0, s1)
                for s in (lo, hi):
                    if s > 0 and s < 1:
                        qq = 0.0
                        for j in range(3):
                            Q[n, j] = q[i, j] + s * (q[j2, j] - q[i, j])
                            qq += Q[n, j] * Q[n, j]
                        scale = max(scale, qq)
                        n += 1
        if n == 0:
            out[r] = np.inf
            continue
        scale += 1e-300
        dmin = np.inf
        pos, neg = True, True
        area = 0.0
        for m in range(n):
            m2 = m + 1 if m + 1 < n else 0
            d0, d1, d2 = Q[m2, 0] - Q[m, 0], Q[m2, 1] - Q[m, 1], Q[m2, 2] - Q[m, 2]
            dd = d0 * d0 + d1 * d1 + d2 * d2
            t = -(Q[m, 0] * d0 + Q[m, 1] * d1 + Q[m, 2] * d2) / (dd if dd > 0 else 1.0)
            t = min(max(t, 0.0), 1.0)
            e0, e1, e2 = Q[m, 0] + t * d0, Q[m, 1] + t * d1, Q[m, 2] + t * d2
            dmin = min(dmin, math.sqrt(e0 * e0 + e1 * e1 + e2 * e2))
            # the origin is inside the convex polygon iff every edge turns the same way around it
            c0 = Q[m, 1] * Q[m2, 2] - Q[m, 2] * Q[m2, 1]
            c1 = Q[m, 2] * Q[m2, 0] - Q[m, 0] * Q[m2, 2]
            c2 = Q[m, 0] * Q[m2, 1] - Q[m, 1] * Q[m2, 0]
            turn = c0 * axis[p, 0] + c1 * axis[p, 1] + c2 * axis[p, 2]
            pos = pos and turn >= -1e-12 * scale
            neg = neg and turn <= 1e-12 * scale
            area += turn
        inside = n >= 3 and (pos or neg) and abs(area) > 1e-9 * scale
        out[r] = 0.0 if inside else dmin
    return out
