"""OCC (cadquery's OCP) export of ruled B-spline surfaces: faces, sewing, STEP AP214 / IGES in
millimetres with fixed time stamps (equal shapes give equal bytes), and a read-back report."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from pipeline.fabrication.ruled_surface import RuledPatch


def occ_surface(patch: RuledPatch, scale: float = 1.0):
    """``Geom_BSplineSurface`` with the patch's poles (× ``scale``) and knots: u cubic, v degree 1."""
    from OCP.Geom import Geom_BSplineSurface
    from OCP.gp import gp_Pnt
    from OCP.TColgp import TColgp_Array2OfPnt
    from OCP.TColStd import TColStd_Array1OfInteger, TColStd_Array1OfReal

    knots, mults = np.unique(patch.t, return_counts=True)
    npu = len(patch.poles_a)
    poles = TColgp_Array2OfPnt(1, npu, 1, 2)
    for i in range(npu):
        pa, pb = patch.poles_a[i] * scale, patch.poles_b[i] * scale
        poles.SetValue(i + 1, 1, gp_Pnt(*map(float, pa)))
        poles.SetValue(i + 1, 2, gp_Pnt(*map(float, pb)))
    uk = TColStd_Array1OfReal(1, len(knots))
    um = TColStd_Array1OfInteger(1, len(knots))
    for i, (k, m) in enumerate(zip(knots, mults)):
        uk.SetValue(i + 1, float(k))
        um.SetValue(i + 1, int(m))
    vk = TColStd_Array1OfReal(1, 2)
    vm = TColStd_Array1OfInteger(1, 2)
    vk.SetValue(1, 0.0)
    vk.SetValue(2, 1.0)
    vm.SetValue(1, 2)
    vm.SetValue(2, 2)
    return Geom_BSplineSurface(poles, uk, vk, um, vm, patch.degree, 1)


class quiet_stdout:
    """Silence OCC's C++ console output (STEP/IGES statistics) at the file-descriptor level: stages
    must not print."""

    def __enter__(self):
        import os
        import sys

        sys.stdout.flush()
        self._saved = os.dup(1)
        self._null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(self._null, 1)
        return self

    def __exit__(self, *exc):
        import os

        os.dup2(self._saved, 1)
        os.close(self._saved)
        os.close(self._null)
        return False


def build_shell(patches: list, scale: float, tol: float):
    """Faces of all patches sewn together (``BRepBuilderAPI_Sewing`` with ``tol``); returns
    ``(shape, faces, free_edges, valid)``.  A single face that sewing leaves alone is returned in a
    compound of its own."""
    from OCP.BRep import BRep_Builder
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_Sewing
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.TopoDS import TopoDS_Compound

    if not patches:
        raise ValueError("no patches to build")
    sew = BRepBuilderAPI_Sewing(tol)
    faces = []
    for p in patches:
        f = BRepBuilderAPI_MakeFace(occ_surface(p, scale), 1e-7).Face()
        faces.append(f)
        sew.Add(f)
    sew.Perform()
    shape = sew.SewedShape()
    if shape.IsNull():
        comp = TopoDS_Compound()
        b = BRep_Builder()
        b.MakeCompound(comp)
        for f in faces:
            b.Add(comp, f)
        shape = comp
    return shape, faces, int(sew.NbFreeEdges()), bool(BRepCheck_Analyzer(shape).IsValid())


_STEP_TIME = re.compile(r"('\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d')")


def export_step(shape, path: Path) -> None:
    """STEP AP214 in millimetres; the header time stamp is fixed so equal shapes give equal bytes."""
    from OCP.Interface import Interface_Static
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer

    Interface_Static.SetCVal_s("write.step.schema", "AP214IS")
    Interface_Static.SetCVal_s("write.step.unit", "MM")
    Interface_Static.SetCVal_s("write.step.product.name", "devfab ruled surfaces")  # else a session counter
    with quiet_stdout():
        w = STEPControl_Writer()
        w.Transfer(shape, STEPControl_AsIs)
        status = int(w.Write(str(path)))
    if status != 1:
        raise RuntimeError(f"STEP writer failed on {path}")
    text = path.read_text()
    text = _STEP_TIME.sub("'1970-01-01T00:00:00'", text, count=1)
    text = re.sub(r"'devfab ruled surfaces \d+'", "'devfab ruled surfaces'", text)  # OCC appends a session counter
    path.write_text(text)


def export_iges(shape, path: Path) -> None:
    """IGES 5.3 (B-spline surfaces, units mm); the global-section dates are fixed for stable bytes."""
    from OCP.IGESControl import IGESControl_Writer

    with quiet_stdout():
        w = IGESControl_Writer("MM", 0)
        w.AddShape(shape)
        w.ComputeModel()
        ok = w.Write(str(path))
    if not ok:
        raise RuntimeError(f"IGES writer failed on {path}")
    lines = path.read_text().splitlines(keepends=True)
    fixed = []
    for line in lines:
        if len(line) >= 73 and line[72] == "G":
            line = re.sub(r"15H\d{8}\.\d{6}", "15H19700101.000000", line)
        fixed.append(line)
    path.write_text("".join(fixed))


def read_step_report(path: Path, iso_samples: int = 7) -> dict:
    """Read a STEP file back with OCC and describe it: validity, shells, faces, B-spline faces, faces of
    degree 1 in v, and the straightness of sampled v-iso-curves (max distance of 9 points on each
    iso-line to the chord through its ends)."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.GeomAbs import GeomAbs_BSplineSurface
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.STEPControl import STEPControl_Reader
    from OCP.TopAbs import TopAbs_FACE, TopAbs_SHELL
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    with quiet_stdout():
        r = STEPControl_Reader()
        status = r.ReadFile(str(path))
        if status == IFSelect_RetDone:
            r.TransferRoots()
    if status != IFSelect_RetDone:
        return {"read": False}
    shape = r.OneShape()
    shells = 0
    ex = TopExp_Explorer(shape, TopAbs_SHELL)
    while ex.More():
        shells += 1
        ex.Next()
    faces = bspline = deg1 = 0
    straight = 0.0
    ex = TopExp_Explorer(shape, TopAbs_FACE)
    while ex.More():
        face = TopoDS.Face_s(ex.Current())
        faces += 1
        ad = BRepAdaptor_Surface(face)
        if ad.GetType() == GeomAbs_BSplineSurface:
            bspline += 1
            if ad.VDegree() == 1:
                deg1 += 1
        surf = BRep_Tool.Surface_s(face)
        u0, u1, v0, v1 = ad.FirstUParameter(), ad.LastUParameter(), ad.FirstVParameter(), ad.LastVParameter()
        for uu in np.linspace(u0, u1, iso_samples):
            pts = np.array([[c for c in (lambda p: (p.X(), p.Y(), p.Z()))(surf.Value(float(uu), float(vv)))]
                            for vv in np.linspace(v0, v1, 9)])
            d = pts[-1] - pts[0]
            Ld = np.linalg.norm(d)
            if Ld > 0:
                straight = max(straight, float(np.linalg.norm(np.cross(pts - pts[0], d / Ld), axis=1).max()))
        ex.Next()
    return {"read": True, "valid": bool(BRepCheck_Analyzer(shape).IsValid()), "shells": shells, "faces": faces,
            "bspline_faces": bspline, "v_degree_1_faces": deg1, "iso_straightness": straight}
