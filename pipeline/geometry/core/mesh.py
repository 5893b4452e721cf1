"""The immutable triangle mesh: ``V``/``F`` plus derived quantities computed once and cached.

Topology comes from :mod:`pipeline.geometry.core.topology`, geometry from
:mod:`pipeline.geometry.core.quantities`; this module only caches them (like trimesh's mesh object:
the arrays are read-only, so a cached value can never go stale).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from pipeline.errors import DegenerateMeshError
from pipeline.geometry.core import quantities as Q
from pipeline.geometry.core.topology import (VertexStars, as_faces, boundary_edges, boundary_loops,
                                             boundary_vertex_mask, connected_components, edge_faces,
                                             euler_characteristic, genus, unique_edges, valence,
                                             vertex_stars)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Mesh:
    """Immutable triangle mesh; derived quantities are computed once and cached.

    ``V`` and ``F`` are copied into read-only arrays on construction (``float64`` / ``int64``),
    so cached properties can never go stale.  Every cached array is read-only as well.
    Equality is identity (arrays are not hashable); compare ``V``/``F`` explicitly.
    """

    V: np.ndarray
    F: np.ndarray

    def __post_init__(self):
        V = np.array(self.V, dtype=np.float64, copy=True).reshape(-1, 3)
        F = as_faces(np.array(self.F, dtype=np.int64, copy=True))
        if F.size and (F.min() < 0 or F.max() >= len(V)):
            raise DegenerateMeshError(
                f"face indices must lie in [0, {len(V)}), got [{F.min()}, {F.max()}]; "
                "fix the face array."
            )
        object.__setattr__(self, "V", _readonly(V))
        object.__setattr__(self, "F", _readonly(F))

    # sizes --------------------------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        return len(self.V)

    @property
    def n_faces(self) -> int:
        return len(self.F)

    @property
    def n_edges(self) -> int:
        return len(self.edges)

    # topology -----------------------------------------------------------------------------
    @functools.cached_property
    def _edges_face_edge(self):
        E, fe = unique_edges(self.F)
        return _readonly(E), _readonly(fe)

    @functools.cached_property
    def edges(self) -> np.ndarray:
        return self._edges_face_edge[0]

    @functools.cached_property
    def face_edge(self) -> np.ndarray:
        return self._edges_face_edge[1]

    @functools.cached_property
    def edge_faces(self) -> np.ndarray:
        return _readonly(edge_faces(self.F, self._edges_face_edge))

    @functools.cached_property
    def boundary_edges(self) -> np.ndarray:
        return _readonly(boundary_edges(self.F))

    @functools.cached_property
    def boundary_mask(self) -> np.ndarray:
        return _readonly(boundary_vertex_mask(self.F, self.n_vertices))

    @functools.cached_property
    def boundary_loops(self) -> tuple[np.ndarray, ...]:
        return tuple(_readonly(lp) for lp in boundary_loops(self.F))

    @functools.cached_property
    def stars(self) -> VertexStars:
        s = vertex_stars(self.F, self.n_vertices)
        return VertexStars(*(_readonly(a) for a in s))

    @functools.cached_property
    def valence(self) -> np.ndarray:
        return _readonly(valence(self.F, self.n_vertices))

    @functools.cached_property
    def components(self) -> tuple[int, np.ndarray, np.ndarray]:
        c, vl, fl = connected_components(self.F, self.n_vertices)
        return c, _readonly(vl), _readonly(fl)

    @functools.cached_property
    def euler_characteristic(self) -> np.ndarray:
        return _readonly(euler_characteristic(self.F, self.n_vertices))

    @functools.cached_property
    def genus(self) -> np.ndarray:
        return _readonly(genus(self.F, self.n_vertices))

    @functools.cached_property
    def is_closed(self) -> bool:
        return len(self.boundary_edges) == 0

    # geometry -----------------------------------------------------------------------------
    @functools.cached_property
    def areas(self) -> np.ndarray:

        return _readonly(Q.face_areas(self.V, self.F))

    @functools.cached_property
    def normals(self) -> np.ndarray:

        return _readonly(Q.face_normals(self.V, self.F))

    @functools.cached_property
    def edge_lengths(self) -> np.ndarray:
        """``(m,3)`` corner edge lengths (column i opposite corner i)."""

        return _readonly(Q.corner_edge_lengths(self.V, self.F))

    @functools.cached_property
    def unique_edge_lengths(self) -> np.ndarray:

        return _readonly(Q.unique_edge_lengths(self.V, self.edges))

    @functools.cached_property
    def angles(self) -> np.ndarray:

        return _readonly(Q.corner_angles(self.V, self.F))

    @functools.cached_property
    def defect(self) -> np.ndarray:

        return _readonly(
            Q.angle_defect(self.V, self.F, angles=self.angles, boundary_mask=self.boundary_mask)
        )

    @functools.cached_property
    def dihedrals(self) -> np.ndarray:

        return _readonly(
            Q.dihedral_angles(self.V, self.F, edges=self._edges_face_edge,
                              edge_faces=self.edge_faces, normals=self.normals)
        )

    @functools.cached_property
    def vertex_areas(self) -> np.ndarray:
        """Mixed Voronoi vertex areas (Meyer et al.)."""

        return _readonly(Q.vertex_areas(self.V, self.F, kind="voronoi"))

    @functools.cached_property
    def bbox(self) -> np.ndarray:
        """``(2,3)`` min and max corner of the bounding box of the referenced vertices."""
        used = np.unique(self.F) if self.F.size else np.arange(len(self.V))
        P = self.V[used] if len(used) else np.zeros((1, 3))
        return _readonly(np.stack([P.min(axis=0), P.max(axis=0)]))

    @functools.cached_property
    def bbox_diagonal(self) -> float:
        return float(np.linalg.norm(self.bbox[1] - self.bbox[0]))

    @functools.cached_property
    def mean_edge_length(self) -> float:
        L = self.unique_edge_lengths
        return float(L.mean()) if len(L) else 0.0
