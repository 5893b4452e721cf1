"""STEP read-back of ruled faces: what OCC hands back is measured on the surface the file holds."""

import numpy as np
import pytest

pytest.importorskip("OCP")

from pipeline.fabrication import occ_export as OCC  # noqa: E402
from pipeline.fabrication.ruled_surface import fit_ruled_patch  # noqa: E402


@pytest.mark.parametrize("degree", [1, 3])
def test_a_closed_rail_read_back_from_step_is_the_written_surface(tmp_path, degree):
    """A closed ruled band (first ruling = last; OCC reads its rails back as periodic, and made
    non-periodic their knot vector reaches beyond the domain): the parameters read back span [0, 1],
    points of the surface evaluated by OCC lie on the numpy surface at the same normalised parameter,
    and linear rails come back as the written rulings (a cubic's knots are not its rulings: not-a-knot)."""
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopoDS import TopoDS

    k = 9
    s = np.linspace(0.0, 2 * np.pi, k)
    A = np.c_[np.cos(s) * 20, np.sin(s) * 12, np.zeros(k)]
    A[-1] = A[0]
    B = A * [0.8, 0.8, 0.0] + [0.0, 0.0, 15.0]
    patch = fit_ruled_patch(A, B, degree=degree)
    shape, _, _, valid = OCC.build_shell([patch], 1.0, 0.01)
    assert valid
    OCC.export_step(shape, tmp_path / "band.step")
    back = OCC.read_step(tmp_path / "band.step")
    faces = OCC.ruled_bspline_faces(back)
    assert len(faces) == 1
    f = faces[0]
    assert f.u[0] == 0.0 and f.u[-1] == 1.0
    if degree == 1:
        assert len(f.u) == k and np.allclose(f.A, A, atol=1e-6) and np.allclose(f.B, B, atol=1e-6)
    assert np.allclose(f.A[[0, -1]], A[0], atol=1e-6)        # the closed rail starts and ends at its seam
    ad = BRepAdaptor_Surface(TopoDS.Face_s(OCC.subshapes(back, TopAbs_FACE)[0]))
    u0, u1 = ad.FirstUParameter(), ad.LastUParameter()
    for x in np.linspace(0.0, 1.0, 13):
        for v in (0.0, 0.4, 1.0):
            p = ad.Value(u0 + x * (u1 - u0), ad.FirstVParameter() + v * (ad.LastVParameter() - ad.FirstVParameter()))
            q = f.evaluate(np.array([[x]]), np.array([[v]])).reshape(3)
            assert np.allclose([p.X(), p.Y(), p.Z()], q, atol=1e-6)
