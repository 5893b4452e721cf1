"""cut: cut the developed mesh into topological disks through its seam vertices (thesis §7.3.3).

Seam vertices are interior vertices whose developability energy (the develop stage's per-vertex
field) exceeds ``epsilon`` — optionally after smoothing the field and after excluding the
lowest-energy fraction as the authors did. With ``measure: angle_defect`` the threshold applies to |K|
instead: after the develop stage's finish many intrinsically flat vertices (|K| < 1e-3, flattenable
with no visible distortion) keep a small energy because their stars are slightly bent; thresholding |K| cuts only where
flattening would have to distort (docs/decisions.md, "Cut and flatten"). The cut graph is a Steiner
tree over the seam vertices and the boundary loops in a ruling-aligned metric (``b``: a cut along the
rulings, which are straight in the flattening, keeps the outlines from turning) that is cheaper along
creases (``crease_deg``, ``crease_cost``: a cut crease needs no score line), plus ``2g`` loops for
each handle (:mod:`pipeline.geometry.parameterization.seams` and
:mod:`pipeline.geometry.parameterization.cutgraph` have the details). The output is the CUT mesh:
faces in the developed mesh's order, vertices duplicated along the cut, with maps back.

Artifact (the flatten stage relies on it):

* ``V`` 3-D positions of the cut vertices, ``F`` the developed faces re-pointed to them;
* ``vertex_fields``: ``source_vertex`` (int64, developed vertex copied), ``energy`` and ``ruling``
  (carried over), ``seam`` (uint8, 1 at copies of the cut's terminals: the seam vertices plus the
  ones added to open closed genus-0 parts, listed in ``info["extra_terminals"]``);
* ``face_fields["component"]`` (int64, 0..k-1), ``arrays["cut_edges"]`` (int64 ``(c,2)`` developed
  vertex pairs, sorted rows).  The two copies of a cut edge are the two boundary edges of the cut
  mesh with equal ``source_vertex`` pairs that are not original boundary edges.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from pipeline.artifacts import ArtifactSchema, MeshArtifact, array, face, vertex
from pipeline.config import StageConfig
from pipeline.geometry.parameterization.seams import CutSettings, cut_developed, cut_metrics

NAME = "cut"
DESCRIPTION = "seam vertices → Steiner tree + homotopy loops → cut mesh (one disk per component)"
INPUTS = ("develop",)

ARTIFACT = ArtifactSchema(
    vertex_fields=(
        vertex("source_vertex", "int64", (), "developed-mesh vertex this cut vertex copies"),
        vertex("energy", "float64", (), "develop energy, carried over"),
        vertex("ruling", "float64", (3,), "develop ruling direction, carried over"),
        vertex("seam", "uint8", (), "1 at copies of the cut's terminals (seam vertices and added ones)"),
    ),
    face_fields=(face("component", "int64", (), "connected component of the developed mesh, 0..k-1"),),
    arrays=(array("cut_edges", "int64", ("c", 2), "cut edges as developed vertex pairs, sorted rows"),),
    metrics={"components": "connected components", "cut_edges": "edges on the cut",
             "cut_length_over_diag": "cut length over the bounding-box diagonal"})


class SmoothEnergy(StageConfig):
    """Smooth the per-vertex energy before thresholding, so seams come out as curves, not speckle."""

    energy: Literal["laplacian", "hessian", "curved_hessian"] = "laplacian"
    alpha: float = Field(1.0, gt=0, description="scale-free fidelity weight relative to the mean edge length h "
                         "(α' = alpha / h⁴): detail shorter than about h·alpha^(-1/4) is smoothed away")


class Config(StageConfig):
    epsilon: float = Field(1e-3, ge=0, description="interior vertices with energy above this are seam vertices "
                           "(a proxy for material stiffness: paper small, leather large)")
    measure: Literal["energy", "angle_defect"] = Field(
        "energy", description="what epsilon thresholds: the develop stage's developability energy (the paper), "
        "or |angle defect| |K| in radians (the intrinsic obstruction to flattening: a vertex with K = 0 flattens "
        "exactly however its star is bent)")
    drop_lowest_fraction: float = Field(0.1, ge=0, lt=1, description="vertices at or below this quantile of the "
                                        "interior energies are never seams (the authors used 0.1); 0: off")
    smooth_energy: SmoothEnergy | None = Field(None, description="smooth the energy field first (null: off)")
    a: float = Field(1.0, ge=0, description="weight of the edge length in the cut metric")
    b: float = Field(10.0, ge=0, description="weight of the misalignment with the ruling, |e|·(1 − (ê·r)²): rulings "
                     "are straight in the flattening, so a cut along them does not turn there (10: an edge across "
                     "the rulings costs 11 times its length, one along them its length)")
    crease_deg: float = Field(20.0, ge=0, le=180, description="an edge whose |dihedral| exceeds this (degrees) is a "
                              "crease (the sheets' crease_deg, 20°: cut there, it needs no score line)")
    crease_cost: float = Field(0.1, gt=0, le=1, description="the cut metric of a crease edge is this times its "
                               "cost elsewhere, so the cut runs along the folds the surface already has (1: off)")

    @model_validator(mode="after")
    def _positive_metric(self):
        if self.a + self.b <= 0:
            raise ValueError("a and b cannot both be 0 (the cut metric would vanish)")
        return self


def cut_settings(config: Config) -> CutSettings:
    """The geometry settings of ``config`` (:class:`~pipeline.geometry.parameterization.seams.CutSettings`)."""
    smooth = config.smooth_energy
    return CutSettings(measure=config.measure, epsilon=config.epsilon, drop_lowest_fraction=config.drop_lowest_fraction,
                       smooth=None if smooth is None else (smooth.energy, smooth.alpha), a=config.a, b=config.b,
                       crease_deg=config.crease_deg, crease_cost=config.crease_cost)


def _artifact(cut, energy, ruling) -> MeshArtifact:
    """The cut mesh with the develop fields carried over (see the module docstring)."""
    src, cg = cut.source, cut.graph
    ruling = np.zeros((len(src), 3)) if ruling is None else np.asarray(ruling, dtype=np.float64).reshape(-1, 3)[src]
    vf = {"source_vertex": src, "energy": np.asarray(energy, dtype=np.float64)[src], "ruling": ruling,
          "seam": cut.seam}
    info = {"genus": [int(x) for x in cg.genus], "extra_terminals": [int(x) for x in cg.extra_terminals],
            "loop_roots": [int(x) for x in cg.roots]}
    return MeshArtifact(V=cut.V, F=cut.F, vertex_fields=vf, face_fields={"component": cut.component},
                        arrays={"cut_edges": cut.cut_edges}, metrics=cut_metrics(cut), info=info)


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    """Cut ``inputs['develop']`` (V, F, vertex_fields energy/ruling) into disks; see the module docstring."""
    dev = inputs["develop"]
    vf = dev.vertex_fields
    energy = vf["energy"] if "energy" in vf else np.zeros(len(dev.V))
    ruling = vf.get("ruling")
    with context.progress(total=1, desc="cut graph", unit="step") as bar:
        cut = cut_developed(dev.V, dev.F, energy, ruling, cut_settings(config))
        bar.update()
    return _artifact(cut, energy, ruling)


def preview(artifact: MeshArtifact, path: Path) -> None:
    """The developed mesh (shaded, one tint per component) with the cut drawn in red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    from pipeline.reports.preview import PREVIEW_DPI, frame_3d_axes, save_png, shaded_face_colors, view_direction

    src = np.asarray(artifact.vertex_fields["source_vertex"])
    V, Fc = np.asarray(artifact.V), np.asarray(artifact.F)
    comp = np.asarray(artifact.face_fields["component"])
    F = src[Fc]  # developed-mesh faces (positions are the same)
    n = int(src.max()) + 1 if len(src) else 0
    P = np.zeros((n, 3))
    P[src] = V
    colors = shaded_face_colors(P, F, comp.astype(float) if comp.max(initial=0) > 0 else None, cmap="Pastel1")
    fig = plt.figure(figsize=(6.0, 4.5), dpi=PREVIEW_DPI)
    ax = fig.add_subplot(111, projection="3d", computed_zorder=False)
    ax.set_proj_type("ortho")
    ax.add_collection3d(Poly3DCollection(P[F], facecolors=colors, edgecolors=(0, 0, 0, 0.12), linewidths=0.2))
    # back-face culling for the overlay (painter-sorted faces cannot hide lines in mplot3d): an edge or
    # seam dot is drawn strongly if one of its faces faces the viewer, faintly otherwise
    N = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])
    front_face = N @ view_direction() > 0       # the view frame_3d_axes sets
    ce = np.asarray(artifact.arrays["cut_edges"]).reshape(-1, 2)
    if len(ce):
        from pipeline.geometry.core.topology import edge_faces, unique_edges

        E, fe = unique_edges(F)
        ef = edge_faces(F, (E, fe))
        pos = np.searchsorted(E[:, 0] * n + E[:, 1], ce[:, 0] * n + ce[:, 1])
        f2 = ef[pos]
        front = (front_face[f2[:, 0]] & (f2[:, 0] >= 0)) | (front_face[f2[:, 1]] & (f2[:, 1] >= 0))
        for sel, alpha, lw in ((~front, 0.25, 0.8), (front, 1.0, 1.4)):
            if sel.any():
                ax.add_collection3d(Line3DCollection(P[ce[sel]], colors=(0.85, 0.1, 0.1, alpha), linewidths=lw))
    seam = np.asarray(artifact.vertex_fields["seam"]).astype(bool)
    if seam.any():
        vfront = np.zeros(n, dtype=bool)
        vfront[F[front_face].ravel()] = True
        sv = np.unique(src[seam])
        for sel, alpha in ((~vfront[sv], 0.25), (vfront[sv], 1.0)):
            if sel.any():
                S = P[sv[sel]]
                ax.scatter(S[:, 0], S[:, 1], S[:, 2], s=3, c=[(0, 0, 0, alpha)], depthshade=False)
    frame_3d_axes(ax, P)
    m = artifact.metrics
    ax.set_title(f"cut: {int(m.get('seam_vertices', 0))} seam vertices, {int(m.get('cut_edges', 0))} cut edges, "
                 f"length {m.get('cut_length_over_diag', 0.0):.2f}×diag, {int(m.get('components', 0))} piece(s)",
                 fontsize=9)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)
