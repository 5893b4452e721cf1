"""OCC (cadquery's OCP) export of ruled B-spline surfaces: faces, sewing, STEP AP214 / IGES in
millimetres with fixed time stamps (equal shapes give equal bytes), and the file read back: a report
(validity, shells, faces per shell, free edges, area) and its faces as ruled B-spline surfaces
(:func:`ruled_bspline_faces`), so twist and deviation are measured on what the file holds."""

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
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Controller, STEPControl_Writer

    STEPControl_Controller.Init_s()  # registers the write.step.* parameters: else the first call's are ignored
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


def read_step(path: Path):
    """The shape of a STEP file read back with OCC (``None`` when it cannot be read)."""
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.STEPControl import STEPControl_Reader

    with quiet_stdout():
        r = STEPControl_Reader()
        status = r.ReadFile(str(path))
        if status == IFSelect_RetDone:
            r.TransferRoots()
    return r.OneShape() if status == IFSelect_RetDone else None


def subshapes(shape, kind) -> list:
    """The sub-shapes of ``shape`` of TopAbs kind ``kind`` in explorer order."""
    from OCP.TopExp import TopExp_Explorer

    out = []
    ex = TopExp_Explorer(shape, kind)
    while ex.More():
        out.append(ex.Current())
        ex.Next()
    return out


def faces_per_shell(shape) -> list[int]:
    """Number of faces in each shell of ``shape`` (faces outside any shell count as shells of one)."""
    from OCP.TopAbs import TopAbs_FACE, TopAbs_SHELL

    shells = subshapes(shape, TopAbs_SHELL)
    counts = [len(subshapes(sh, TopAbs_FACE)) for sh in shells]
    loose = len(subshapes(shape, TopAbs_FACE)) - sum(counts)
    return counts + [1] * max(loose, 0)


def free_edge_count(shape) -> int:
    """Edges of ``shape`` bounding exactly one face (the free boundary after sewing)."""
    from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE
    from OCP.TopExp import TopExp
    from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape

    m = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, m)
    return sum(1 for i in range(1, m.Extent() + 1) if m.FindFromIndex(i).Size() == 1)


def free_edge_samples(shape, n: int = 5) -> np.ndarray:
    """``(e, n, 3)`` points evenly spaced in parameter along every free edge of ``shape`` (bounding
    one face; degenerate edges, e.g. at a cone's apex, skipped)."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepAdaptor import BRepAdaptor_Curve
    from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE
    from OCP.TopExp import TopExp
    from OCP.TopoDS import TopoDS
    from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape

    m = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, m)
    out = []
    for i in range(1, m.Extent() + 1):
        edge = TopoDS.Edge_s(m.FindKey(i))
        if m.FindFromIndex(i).Size() != 1 or BRep_Tool.Degenerated_s(edge):
            continue
        c = BRepAdaptor_Curve(edge)
        out.append([(lambda q: (q.X(), q.Y(), q.Z()))(c.Value(float(t)))
                    for t in np.linspace(c.FirstParameter(), c.LastParameter(), n)])
    return np.array(out, float).reshape(-1, n, 3)


def shape_area(shape) -> float:
    """Surface area of ``shape`` (OCC's ``BRepGProp.SurfaceProperties``)."""
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(shape, props)
    return float(props.Mass())


def ruled_bspline_faces(shape) -> list[RuledPatch]:
    """Every face of ``shape`` that is a non-rational B-spline surface of degree 1 in v with two
    v-poles (a ruled surface ``(1 − v) A(u) + v B(u)``) as a :class:`RuledPatch` (its knots and poles
    as read; ``u`` the distinct knots of its domain, ``A``/``B`` the rails there), the domain mapped to
    ``[0, 1]``: numpy measures (twist, area, deviation) then run on exactly what the file holds.  The
    domain of a degree-k B-spline is ``[t_k, t_{n}]`` (n poles): a periodic rail made non-periodic has
    an unclamped knot vector reaching beyond it, where the spline is not the surface."""
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.GeomAbs import GeomAbs_BSplineSurface
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopoDS import TopoDS
    from scipy.interpolate import BSpline

    out = []
    for f in subshapes(shape, TopAbs_FACE):
        ad = BRepAdaptor_Surface(TopoDS.Face_s(f))
        if ad.GetType() != GeomAbs_BSplineSurface:
            continue
        bs = ad.BSpline()
        if bs.IsUPeriodic():  # OCC stores a closed rail as periodic: its clamped form is the same surface
            bs = bs.Copy()
            bs.SetUNotPeriodic()
        if bs.VDegree() != 1 or bs.NbVPoles() != 2 or bs.IsURational() or bs.IsVRational():
            continue
        knots = np.array([bs.UKnot(i) for i in range(1, bs.NbUKnots() + 1)])
        mults = np.array([bs.UMultiplicity(i) for i in range(1, bs.NbUKnots() + 1)])
        k = bs.UDegree()
        t = np.repeat(knots, mults)
        lo, hi = t[k], t[len(t) - k - 1]                # the domain (the whole vector when clamped)
        t = (t - lo) / (hi - lo)
        poles = np.array([[(lambda q: (q.X(), q.Y(), q.Z()))(bs.Pole(i, j)) for j in (1, 2)]
                          for i in range(1, bs.NbUPoles() + 1)])
        u = np.unique(t[k:len(t) - k])
        out.append(RuledPatch(t=t, degree=k, poles_a=poles[:, 0], poles_b=poles[:, 1], u=u,
                              A=BSpline(t, poles[:, 0], k)(u), B=BSpline(t, poles[:, 1], k)(u)))
    return out


def step_report(shape, iso_samples: int = 7) -> dict:
    """Describe a shape read back from STEP: validity, shells, faces (per shell), free edges, area,
    B-spline faces, faces of degree 1 in v, and the straightness of sampled v-iso-curves (max distance
    of 9 points on each iso-line to the chord through its ends)."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.GeomAbs import GeomAbs_BSplineSurface
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopoDS import TopoDS

    if shape is None:
        return {"read": False}
    faces = bspline = deg1 = 0
    straight = 0.0
    for f in subshapes(shape, TopAbs_FACE):
        face = TopoDS.Face_s(f)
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
    per_shell = faces_per_shell(shape)
    return {"read": True, "valid": bool(BRepCheck_Analyzer(shape).IsValid()), "shells": len(per_shell),
            "faces": faces, "faces_per_shell": per_shell, "free_edges": free_edge_count(shape),
            "area": shape_area(shape), "bspline_faces": bspline, "v_degree_1_faces": deg1,
            "iso_straightness": straight}


def read_step_report(path: Path, iso_samples: int = 7) -> dict:
    """:func:`step_report` of the STEP file at ``path`` read back with OCC."""
    return step_report(read_step(path), iso_samples)
