"""4-1 midpoint subdivision: counts, shape preservation, orientation, topology."""

import numpy as np
import trimesh

from pipeline.geometry.core.topology import boundary_loops, euler_characteristic, is_consistently_oriented
from pipeline.geometry.core.quantities import face_areas, face_normals
from pipeline.geometry.core.subdivision import midpoint_subdivide


def test_counts_area_normals_and_topology():
    ico = trimesh.creation.icosphere(subdivisions=1)
    V, F = np.asarray(ico.vertices), np.asarray(ico.faces, dtype=np.int64)
    V2, F2 = midpoint_subdivide(V, F)
    n_edges = len(V) + len(F) - 2  # Euler: V - E + F = 2
    assert len(V2) == len(V) + n_edges and len(F2) == 4 * len(F)
    assert np.array_equal(V2[: len(V)], V)
    # each child lies in its parent's plane, a quarter of its area, same normal
    areas = face_areas(V2, F2).reshape(-1, 4)
    assert np.allclose(areas, face_areas(V, F)[:, None] / 4)
    assert np.allclose(face_normals(V2, F2).reshape(-1, 4, 3), face_normals(V, F)[:, None, :])
    assert is_consistently_oriented(F2)
    assert euler_characteristic(F2, len(V2)).tolist() == [2]


def test_open_mesh_boundary_and_fields():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.2]], float)
    F = np.array([[0, 1, 2], [1, 3, 2]])
    V2, F2, fields = midpoint_subdivide(V, F, {"h": V[:, 2]})
    loops = boundary_loops(F2)
    assert len(loops) == 1 and len(loops[0]) == 8
    assert np.allclose(fields["h"], V2[:, 2])  # linear fields are reproduced exactly
