"""Rulings and PQ strips (thesis §7.1, Definition 7.2, Lemmas 7.1-7.2) on exactly developable meshes."""

import numpy as np
import pytest

from pipeline.geometry.core.topology import boundary_vertex_mask
from pipeline.geometry.rulings.edge_strips import (END, FLAT, HINGE, SEAM, classify_edges, classify_vertices,
                                       default_dihedral_tol, extract_strips, line_fit_error, patch_rails,
                                       plane_fit_error, trace_chains)
from tests import ruled_meshes as rm

TOL = np.radians(1e-3)  # exact meshes: anything bending at all is a ruling


def directions(V, d):
    return np.array([(V[c[-1]] - V[c[0]]) / np.linalg.norm(V[c[-1]] - V[c[0]]) for c in d.rulings])


def test_cylinder_generators_are_the_rulings():
    V, F = rm.cylinder(k=32, rows=4)
    d = extract_strips(V, F, TOL)
    assert len(d.rulings) == 32
    D = directions(V, d)
    assert np.allclose(np.abs(D[:, 2]), 1.0, atol=1e-12)  # parallel to the axis
    assert d.ruling_straightness.max() < 1e-12
    assert np.allclose(d.ruling_length, 2.0)
    assert all(len(c) == 5 for c in d.rulings)  # boundary to boundary through 3 hinge vertices
    interior = ~boundary_vertex_mask(F, len(V))
    assert np.all(d.vertex_class[interior] == HINGE) and np.all(d.vertex_class[~interior] == END)
    # one closed patch of 32 strips, every ruling once (the first repeated at the end)
    assert len(d.patches) == 1 and d.patches[0]["closed"]
    pa = d.patches[0]
    assert len(pa["rulings"]) == 33 and pa["rulings"][0] == pa["rulings"][-1]
    assert sorted(set(pa["rulings"])) == list(range(32))
    assert d.stats["strip_area_share"] == pytest.approx(1.0)
    assert d.strip_planarity.max() < 1e-12
    # consistent orientation: rail A entirely on one boundary circle
    A, B = patch_rails(V, d, pa)
    assert np.ptp(A[:, 2]) == 0 and np.ptp(B[:, 2]) == 0 and A[0, 2] != B[0, 2]


def test_cone_rulings_point_to_the_apex():
    apex = np.array([0.0, 0.0, 3.0])
    V, F = rm.cone(k=24, rows=4, apex=apex)
    d = extract_strips(V, F, TOL)
    assert len(d.rulings) == 24 and len(d.patches) == 1 and d.patches[0]["closed"]
    for c in d.rulings:
        a, b = V[c[0]], V[c[-1]]
        assert np.linalg.norm(np.cross(b - a, apex - a)) < 1e-12  # the line through a, b meets the apex
    assert d.ruling_straightness.max() < 1e-12 and d.strip_planarity.max() < 1e-12


def test_generalised_cylinder_rulings_parallel():
    dvec = np.array([0.2, 0.1, 1.0])
    V, F = rm.generalised_cylinder(k=40, rows=3, d=dvec)
    d = extract_strips(V, F, TOL)
    D = directions(V, d)
    assert np.allclose(np.abs(D @ (dvec / np.linalg.norm(dvec))), 1.0, atol=1e-12)
    # the wave's inflection region can be flat; all bent rulings come in one open patch
    assert len(d.patches) >= 1 and not any(p["closed"] for p in d.patches)
    assert d.strip_planarity.max() < 1e-12


def test_tangent_developable_rulings_as_constructed():
    V, F = rm.tangent_developable(k=40, rows=3)
    d = extract_strips(V, F, TOL)
    # interior rulings of the construction: every grid column except the first and last
    assert len(d.rulings) == 38
    ends = {tuple(sorted((int(c[0]), int(c[-1])))) for c in d.rulings}
    expected = {(4 * i, 4 * i + 3) for i in range(1, 39)}
    assert ends == expected
    assert len(d.patches) == 1 and len(d.patches[0]["rulings"]) == 38
    assert d.strip_planarity.max() < 1e-12 and d.ruling_straightness.max() < 1e-12


def test_folded_sheet_folds_are_rulings_and_creases():
    V, F = rm.folded_sheet(rows=4, cols_per_panel=3, folds=(0.6, -0.5, 0.7))
    d = extract_strips(V, F, TOL)
    assert len(d.rulings) == 3 and d.ruling_crease.all()
    assert d.stats["regions"] == 4 and d.stats["strips"] == 2 and d.stats["planar_polygons"] == 2
    assert np.allclose(np.sort(d.ruling_dihedral), np.sort(np.abs([0.6, 0.5, 0.7])))
    assert len(d.patches) == 2 and all(len(p["rulings"]) == 2 for p in d.patches)
    # without crease splitting the two strips form one patch of three rulings
    d2 = extract_strips(V, F, TOL, crease_tol=np.pi)
    assert len(d2.patches) == 1 and len(d2.patches[0]["rulings"]) == 3


def test_capped_prism_sides_and_seams():
    V, F = rm.capped_prism(n=6, rows=3)
    d = extract_strips(V, F, TOL)
    assert len(d.rulings) == 6 and d.stats["seam_edges"] == 12
    assert np.all(np.abs(directions(V, d)[:, 2]) > 1 - 1e-12)
    corners = np.flatnonzero(d.vertex_class == SEAM)
    assert len(corners) == 12
    assert d.stats["planar_polygons"] == 2  # the caps
    assert len(d.patches) == 6  # 60° folds are creases: one planar strip per side
    d2 = extract_strips(V, F, TOL, crease_tol=np.pi)
    assert len(d2.patches) == 1 and d2.patches[0]["closed"] and len(d2.patches[0]["rulings"]) == 7


def test_cylinder_meets_cone_at_a_seam():
    V, F = rm.cylinder_cone(k=24, rows=3)
    d = extract_strips(V, F, TOL)
    assert d.stats["seam_edges"] == 24 and d.stats["vertices_seam"] == 24
    assert len(d.rulings) == 48 and len(d.patches) == 2 and all(p["closed"] for p in d.patches)
    for pa in d.patches:
        A, B = patch_rails(V, d, pa)
        assert np.ptp(A[:, 2]) < 1e-12 and np.ptp(B[:, 2]) < 1e-12
    assert d.stats["strip_area_share"] == pytest.approx(1.0)


def test_tolerance_above_bending_leaves_one_flat_region():
    V, F = rm.cylinder(k=32, rows=2)
    d = extract_strips(V, F, np.radians(20.0))  # generators bend by 11.25°
    assert len(d.rulings) == 0 and d.stats["regions"] == 1 and np.all(d.vertex_class == FLAT)
    assert d.stats["strip_area_share"] == 0.0


def test_default_tolerance_from_scale():
    V, F = rm.cylinder(k=32, rows=4)
    tol = default_dihedral_tol(V, F)
    assert np.radians(0.05) <= tol <= np.radians(5.0)
    assert default_dihedral_tol(V * 7.0, F) == pytest.approx(tol)  # scale free


def test_zigzag_vertex_is_a_seam_not_a_hinge():
    """Two bent edges that are not antiparallel (a kinked crease) make a seam vertex (Lemma 7.1)."""
    V, F = rm.cylinder(k=16, rows=2)
    V = V.copy()
    mid = np.flatnonzero(np.isclose(V[:, 2], 1.0))
    V[mid[0]] *= [1.3, 1.3, 1.0]  # push one generator's middle vertex outwards: the generator kinks
    E, ef, phi, bent = classify_edges(V, F, TOL)
    cls, ptr, inc = classify_vertices(V, F, E, bent, np.radians(5.0))
    assert cls[mid[0]] == SEAM
    chains = trace_chains(E, bent, cls, ptr, inc)
    assert all(np.all(cls[c[1:-1]] == HINGE) for c, _, closed in chains if not closed)


def test_fit_errors():
    P = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.1]], float)
    assert plane_fit_error(P) == pytest.approx(0.025, rel=1e-2)  # tilted least-squares plane
    assert line_fit_error(np.array([[0, 0, 0], [0.5, 0.2, 0], [1, 0, 0]])) == pytest.approx(0.2)
