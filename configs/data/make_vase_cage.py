"""Write ``vase_cage.obj``: a hand-made ~100-face coarse design cage for configs/design.yaml.

A twisted vase: 6 rings of 9 vertices lofted along the height (radius swelling and narrowing, each
ring turned a little further than the one below), a closed bottom (one centre vertex, a triangle
fan) and an open top. 5 * 9 * 2 + 9 = 99 triangles, counter-clockwise = outward.

Usage: python configs/data/make_vase_cage.py   (rewrites configs/data/vase_cage.obj)
"""

from pathlib import Path

import numpy as np

RINGS = 6
SEGMENTS = 9
HEIGHTS = [0.0, 0.35, 0.75, 1.15, 1.5, 1.8]
RADII = [0.45, 0.75, 0.8, 0.55, 0.45, 0.6]
TWIST = np.radians(12.0)  # per ring


def cage() -> tuple[np.ndarray, np.ndarray]:
    V = []
    for r in range(RINGS):
        phase = r * TWIST + (np.pi / SEGMENTS if r % 2 else 0.0)  # stagger rings: near-equilateral faces
        for s in range(SEGMENTS):
            a = phase + 2 * np.pi * s / SEGMENTS
            V.append([RADII[r] * np.cos(a), HEIGHTS[r], RADII[r] * np.sin(a)])
    V.append([0.0, -0.1, 0.0])  # bottom centre
    F = []
    idx = lambda r, s: r * SEGMENTS + s % SEGMENTS
    for r in range(RINGS - 1):
        for s in range(SEGMENTS):
            a, b = idx(r, s), idx(r, s + 1)
            c, d = idx(r + 1, s), idx(r + 1, s + 1)
            if r % 2 == 0:  # upper ring is shifted forward by half a segment
                F += [[a, c, b], [b, c, d]]
            else:
                F += [[a, d, b], [a, c, d]]
    centre = len(V) - 1
    F += [[centre, idx(0, s), idx(0, s + 1)] for s in range(SEGMENTS)]
    return np.asarray(V), np.asarray(F)


def main() -> None:
    V, F = cage()
    # orient outward: the y axis runs up, so a face's normal should point away from the axis
    c = V[F].mean(axis=1)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    out = c.copy()
    out[:, 1] = 0.0
    out[np.linalg.norm(out, axis=1) < 1e-9] = [0, -1, 0]
    flip = (n * out).sum(axis=1) < 0
    F[flip] = F[flip][:, ::-1]
    path = Path(__file__).with_name("vase_cage.obj")
    with path.open("w") as fh:
        fh.write("# devfab design cage: twisted vase, 99 triangles (configs/data/make_vase_cage.py)\n")
        fh.writelines(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in V)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
    print(f"{path}: {len(V)} vertices, {len(F)} faces")


if __name__ == "__main__":
    main()
