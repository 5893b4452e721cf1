"""Test data shared by the test modules: the project's real meshes and small synthetic ones.

``MESHES`` is ``tests/data`` (the real meshes, with their credits in its README). ``read_obj_geometry`` is a deliberately
naive OBJ reader (``v``/``f`` lines only), independent of :mod:`pipeline.io`, so tests of the mesh
core do not depend on the loader they help to check.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

REPO = Path(__file__).resolve().parents[1]
MESHES = REPO / "tests" / "data"


def read_obj_geometry(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of an OBJ file (texture/normal indices ignored, 1-based → 0-based)."""
    V, F = [], []
    for line in Path(path).read_text().splitlines():
        t = line.split()
        if t and t[0] == "v":
            V.append([float(x) for x in t[1:4]])
        elif t and t[0] == "f":
            F.append([int(x.split("/")[0]) - 1 for x in t[1:4]])
    return np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)


def shared_mesh(name: str) -> tuple[np.ndarray, np.ndarray]:
    """``read_obj_geometry`` of ``tests/data/<name>.obj``."""
    return read_obj_geometry(MESHES / f"{name}.obj")


def welded_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """A mesh file read by trimesh (an independent reader) with its vertices welded across texture
    and normal seams: ``(V (n,3) float64, F (m,3) int64)``."""
    m = trimesh.load(str(path), process=False, force="mesh")
    m.merge_vertices(merge_tex=True, merge_norm=True)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def trimesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def icosahedron() -> tuple[np.ndarray, np.ndarray]:
    return trimesh_arrays(trimesh.creation.icosahedron())


def torus(nu=12, nv=8, R=2.0, r=0.7) -> tuple[np.ndarray, np.ndarray]:
    """A (nu × nv)-grid torus of radii R, r, consistently oriented outward."""
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    u = 2 * np.pi * i.ravel() / nu
    v = 2 * np.pi * j.ravel() / nv
    V = np.stack([(R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u), r * np.sin(v)], axis=1)
    idx = lambda a, b: (a % nu) * nv + (b % nv)  # noqa: E731
    a, b = i.ravel(), j.ravel()
    F = np.concatenate([np.stack([idx(a, b), idx(a + 1, b), idx(a + 1, b + 1)], 1),
                        np.stack([idx(a, b), idx(a + 1, b + 1), idx(a, b + 1)], 1)])
    return V, F


def square_torus(nu=32, k=3, R=2.0, s=1.0):
    """A square (side s, k segments per side) revolved about z: four flat/cylindrical developable strips
    meeting at four seam rings; genus 1."""
    c = np.array([(R - s / 2, -s / 2), (R + s / 2, -s / 2), (R + s / 2, s / 2), (R - s / 2, s / 2)])
    prof = np.concatenate([c[q] + (c[(q + 1) % 4] - c[q]) * np.arange(k)[:, None] / k for q in range(4)])
    nv = len(prof)
    t = 2 * np.pi * np.arange(nu) / nu
    V = np.stack([np.outer(np.cos(t), prof[:, 0]).ravel(), np.outer(np.sin(t), prof[:, 0]).ravel(),
                  np.tile(prof[:, 1], nu)], 1)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    i, j = i.ravel(), j.ravel()
    idx = lambda a, b: (a % nu) * nv + (b % nv)  # noqa: E731
    F = np.concatenate([np.stack([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)], 1),
                        np.stack([idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)], 1)])
    return V, F.astype(np.int64)


def mobius_obj(segments: int = 8) -> str:
    """A triangulated Möbius strip: a ring of quads whose last quad joins the first with a half twist."""
    import numpy as np

    t = np.arange(segments) * 2 * np.pi / segments
    lines = []
    for a in t:  # vertex 2i = lower edge, 2i+1 = upper edge, the strip's width vector turning by a/2
        for s in (-0.3, 0.3):
            r = 1 + s * np.cos(a / 2)
            lines.append(f"v {r * np.cos(a)} {r * np.sin(a)} {s * np.sin(a / 2)}")
    for i in range(segments):
        a, b = 2 * i, 2 * i + 1
        if i < segments - 1:
            c, d = 2 * i + 2, 2 * i + 3
        else:  # the half twist: lower joins upper
            c, d = 1, 0
        lines.append(f"f {a + 1} {c + 1} {b + 1}")
        lines.append(f"f {b + 1} {c + 1} {d + 1}")
    return "\n".join(lines) + "\n"


def perturbed_sphere(seed=0, subdivisions=2) -> tuple[np.ndarray, np.ndarray]:
    """An icosphere with radially jittered vertices (15 %): no repeated eigenvalues or tied
    partitions, so finite differences of the energies are meaningful (NOTES.md)."""
    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    rng = np.random.default_rng(seed)
    V = np.asarray(ico.vertices) * (1 + 0.15 * rng.standard_normal((len(ico.vertices), 1)))
    return V, np.asarray(ico.faces, dtype=np.int64)


def thin_limbed_body(limbs: int = 5, length: float = 2.2, width_deg: float = 14.0,
                     subdivisions: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """A unit sphere with ``limbs`` thin limbs: each vertex of an icosphere is pushed out along its
    direction d by ``length · Σ_k exp(−(angle(d, a_k) / width)²)`` over limb axes a_k spread on the
    sphere (a Fibonacci lattice), so each limb is a finger about 2·``width_deg`` wide at its root and
    ``1 + length`` long — the thin parts (ears, legs, wings) of organic scans."""

    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    V, F = np.asarray(ico.vertices, dtype=np.float64), np.asarray(ico.faces, dtype=np.int64)
    k = np.arange(limbs) + 0.5
    z = 1 - 2 * k / limbs
    phi = np.pi * (1 + 5 ** 0.5) * k
    axes = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], axis=1)
    angle = np.arccos(np.clip(V @ axes.T, -1, 1))
    r = 1 + length * np.exp(-(angle / np.deg2rad(width_deg)) ** 2).sum(axis=1)
    return V * r[:, None], F
