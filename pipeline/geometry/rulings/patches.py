"""Which patches of rulings a mesh gets: edge patches kept or split, and traced patches where none lies.

An edge patch (:func:`pipeline.geometry.rulings.edge_strips.extract_strips`) is split where one of
its strips folds over (:func:`split_twisted_patches`); on a flowed mesh, short edge patches whose
chains are not rulings of the surface are dropped (:func:`aligned_edge_patches`).  In ``method: auto``
large level-set patches of the ruling field are laid next (:func:`field_then_traced_patches`,
:mod:`pipeline.geometry.rulings.field_patches`).  Rulings are then traced (:func:`traced_patches`,
:mod:`pipeline.geometry.rulings.traced_strips`) over the curved, developable faces
(:func:`traceable_faces`) that no patch covers and no large planar region holds.  :func:`patches_of`
is the strips stage's choice among these by its ``method``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TraceSettings:
    """Settings of :func:`traced_patches` (the strips stage's ``trace_*`` options; angles in radians).

    ``spacing`` (None: the mean edge length), ``straightness`` (relative chord deviation), ``min_length``
    (None: 2 spacings), ``rail_slope``, ``defect`` (largest |angle defect| at a traced face's corners),
    ``anisotropy`` (largest sqrt(smallest/middle eigenvalue) of the normal tensor), ``max_strip_twist``,
    ``min_rulings``, ``max_spines``, ``refine_rounds``, ``max_deviation`` (largest distance of a strip
    from the mesh as a share of its bounding-box diagonal; None: a quarter spacing), ``max_turn`` (largest
    turn between consecutive rulings of a patch), ``seam_corners`` (traced faces may have this many seam
    corners, ``|K| > defect``), ``spine_gap`` (no spine starts within this many spacings of an earlier
    one), ``end_rulings`` (up to this many rulings added beyond each end of an open patch where they fit): see
    :func:`pipeline.geometry.rulings.traced_strips.trace_patches`."""

    spacing: float | None
    straightness: float
    min_length: float | None
    rail_slope: float
    defect: float
    anisotropy: float
    max_strip_twist: float
    min_rulings: int
    max_spines: int | None
    refine_rounds: int
    max_deviation: float | None = None
    max_turn: float = np.radians(15.0)
    seam_corners: int = 0
    spine_gap: float = 1.0
    end_rulings: int = 0


def trace_settings_of(options) -> TraceSettings:
    """The strips stage's ``trace_*`` options (``options``: its config; ``max_strip_twist_deg`` in
    radians) as a :class:`TraceSettings`."""
    return TraceSettings(spacing=options.trace_spacing, straightness=options.trace_straightness,
                         min_length=options.trace_min_length, rail_slope=options.trace_rail_slope,
                         defect=options.trace_defect, anisotropy=options.trace_anisotropy,
                         max_strip_twist=np.radians(options.max_strip_twist_deg),
                         min_rulings=options.trace_min_rulings, max_spines=options.trace_max_spines,
                         refine_rounds=options.trace_refine_rounds, max_deviation=options.trace_max_deviation,
                         max_turn=np.radians(options.trace_max_turn_deg), seam_corners=options.trace_seam_corners,
                         spine_gap=options.trace_spine_gap, end_rulings=options.trace_end_rulings)


def field_settings_of(options):
    """The strips stage's options of ``method: field`` and ``planar_patches`` (``options``: its config)
    as a :class:`~pipeline.geometry.rulings.field_patches.FieldSettings`: spacing, straightness,
    minimum length, seam defect, strip twist, deviation from the mesh and minimum rulings shared with
    the traced rulings."""
    from pipeline.geometry.rulings.field_patches import FieldSettings

    return FieldSettings(spacing=options.trace_spacing, straightness=options.trace_straightness,
                         min_length=options.trace_min_length, crease=np.radians(options.crease_deg),
                         jump=np.radians(options.field_jump_deg), defect=options.trace_defect,
                         smoothing=options.field_smoothing, epsilon=options.field_epsilon,
                         source=options.field_source, max_strip_twist=np.radians(options.max_strip_twist_deg),
                         max_deviation=options.trace_max_deviation, min_rulings=options.trace_min_rulings)


def residual_of(V, fields, options):
    """``residual(E, phi, bent)`` for :func:`~pipeline.geometry.rulings.edge_strips.extract_strips`: the
    :func:`~pipeline.geometry.rulings.edge_strips.residual_bends` of the develop stage's ruling field and
    energy (``fields``: its vertex fields; ``options``: the strips stage's config), or None
    (``residual_alignment_deg`` unset, or the fields missing)."""
    from pipeline.geometry.rulings.edge_strips import residual_bends

    if options.residual_alignment_deg is None or "ruling" not in fields or "energy" not in fields:
        return None
    ruling, energy = np.asarray(fields["ruling"], float), np.asarray(fields["energy"], float)
    return lambda E, phi, bent: residual_bends(V, E, phi, bent, ruling, energy,
                                               np.radians(options.residual_alignment_deg),
                                               options.residual_energy, np.radians(options.crease_deg))


def split_twisted_patches(V, d, patches: list, max_twist: float) -> list:
    """Edge patches split at every strip whose corner normals differ by more than ``max_twist``
    (:func:`~pipeline.geometry.rulings.traced_strips.strip_normal_angle`; π where the rulings cross or a corner
    is reflex).  The strips of an exact discrete developable are planar and never split."""
    from pipeline.geometry.rulings.traced_strips import strip_normal_angle
    from pipeline.geometry.rulings.edge_strips import patch_rails

    out = []
    for pa in patches:
        A, B = patch_rails(V, d, pa)
        bad = strip_normal_angle(A, B)[:len(A) - 1] > max_twist
        if not bad.any():
            out.append(pa)
            continue
        cut = np.concatenate([[-1], np.flatnonzero(bad), [len(A) - 1]])
        for a, b in zip(cut[:-1], cut[1:]):      # rulings a+1 .. b with strips between them
            if b - a >= 2:
                out.append({"rulings": pa["rulings"][a + 1:b + 1], "reversed": pa["reversed"][a + 1:b + 1],
                            "strips": pa["strips"][a + 1:b], "closed": False})
    return out


def aligned_edge_patches(V, F, d, patches: list, tol: float) -> list:
    """The edge patches, less the short ones whose rulings are mostly not rulings of the surface.

    A chain is a surface ruling when the constant-normal geodesic through its middle
    (:func:`~pipeline.geometry.rulings.tracing.constant_normal_rulings`) turns less than ``tol`` away
    from it; chains bending over 10° (folds) are not tested.  On an irregular triangulation short
    chains of bent edges line up by chance; those patches are left to the traced rulings."""
    from pipeline.geometry.rulings import tracing as RT
    from pipeline.geometry.parameterization.cutgraph import edge_index
    from pipeline.geometry.core.topology import edge_faces, unique_edges

    # only gentle chains are tested: along a chain that bends by more than 10° (a fold) the normal
    # jumps across, and the constant-normal test says nothing
    used = sorted({r for pa in patches for r in pa["rulings"] if d.ruling_dihedral[r] < np.radians(10.0)})
    if not used:
        return patches
    E, fe = unique_edges(F)
    ef = edge_faces(F, (E, fe))
    # the middle edge of each chain, a face beside it, and the chain's end-to-end heading
    mid = [(d.rulings[r][(len(d.rulings[r]) - 1) // 2], d.rulings[r][(len(d.rulings[r]) - 1) // 2 + 1]) for r in used]
    a, b = np.array(mid, dtype=np.int64).T
    e = edge_index(E, int(F.max()) + 1, a, b)
    faces = np.where(ef[e, 0] >= 0, ef[e, 0], ef[e, 1])
    # just inside the face (a geodesic started on the edge itself would zig-zag along it)
    on_edge = (F[faces] == a[:, None]) | (F[faces] == b[:, None])
    bary = np.where(on_edge, 0.45, 0.1)
    heading = np.array([V[d.rulings[r][-1]] - V[d.rulings[r][0]] for r in used])
    heading /= np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-300)
    frame = RT.MeshFrame.of(V, F)
    N = frame.N[faces]
    heading -= np.einsum("ij,ij->i", heading, N)[:, None] * N
    heading /= np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-300)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    _, _, delta = RT.constant_normal_rulings(frame, faces, bary, heading,
                                             np.ones(len(F), dtype=bool), diag, final=False)
    aligned = dict(zip(used, np.abs(delta) <= tol))
    # a short patch (at most 3 rulings: what chance alignments make) goes when most of its tested
    # rulings are not surface rulings; longer patches stay (on a coarse exact mesh a nearly flat chain
    # has too little bend for the test to be sure either way)
    keep = []
    for pa in patches:
        tested = [aligned[r] for r in pa["rulings"] if r in aligned]
        if len(pa["rulings"]) > 3 or not tested or np.mean(tested) >= 0.5:
            keep.append(pa)
    return keep


def traceable_faces(V, F, d, edge_patches: list, field, defect: np.ndarray, h: float,
                    settings: TraceSettings) -> np.ndarray:
    """``(m,) bool``: the faces rulings are traced over — curved and developable
    (:func:`~pipeline.geometry.rulings.tracing.curved_developable_faces`: normal spread at least half the
    flat-edge tolerance, ``settings.anisotropy``, at most ``settings.seam_corners`` corners with
    ``|K| > settings.defect``), in no edge
    patch, and not in a large planar region (at least ``8 h²`` with a plane within ``h/10``; ``h`` the
    mean edge length)."""
    from pipeline.geometry.rulings import tracing as RT

    allowed = RT.curved_developable_faces(F, field, defect, 0.5 * d.dihedral_tol, settings.anisotropy,
                                          settings.defect, settings.seam_corners)
    # large planar regions (at least 8 h² and a plane within h/10) are not traced (planar_patches lays
    # their rulings); the small coplanar groups of a flowed mesh (two to a few dozen faces) are part of
    # its curved pieces
    return allowed & ~edge_patch_faces(F, d, edge_patches) & ~large_planar_regions(V, F, d, h)[d.face_region]


def large_planar_regions(V, F, d, h: float) -> np.ndarray:
    """``(nr,) bool``: the flat regions of ``d`` (faces joined across flat edges) of at least ``8 h²``
    whose vertices lie within ``h/10`` of a plane."""
    from pipeline.geometry.core.quantities import face_areas
    from pipeline.geometry.rulings.edge_strips import plane_fit_error

    planar = np.zeros(len(d.region_is_strip), dtype=bool)
    by_region = np.argsort(d.face_region, kind="stable")
    cuts = np.searchsorted(d.face_region[by_region], np.arange(len(planar) + 1))
    big = np.bincount(d.face_region, weights=face_areas(V, F), minlength=len(planar)) >= 8 * h * h
    for r in np.flatnonzero(big):      # per large flat region: is it a plane? (a loop over regions)
        planar[r] = plane_fit_error(V[np.unique(F[by_region[cuts[r]:cuts[r + 1]]])]) <= 0.1 * h
    return planar


def planar_patches(V, F, d, covered: np.ndarray, settings):
    """Patches of parallel rulings over the large planar regions (:func:`large_planar_regions`) that no
    patch covers yet (``covered (m,) bool``): a plane is developable along any direction, so
    :func:`pipeline.geometry.rulings.field_patches.field_patches` lays its level-set rulings along each
    region's largest extent, ``settings.spacing`` apart (a
    :class:`~pipeline.geometry.rulings.field_patches.FieldSettings`)."""
    from pipeline.geometry.rulings.field_patches import field_patches

    h = float(np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean())
    allowed = large_planar_regions(V, F, d, h)[d.face_region] & ~covered
    res, _, _ = field_patches(V, F, allowed, settings, d.dihedral_tol, planar_regions=d.face_region)
    return res


def with_planar_patches(V, F, d, edge_patches: list, traced, settings):
    """``traced`` (a :class:`~pipeline.geometry.rulings.traced_strips.TracedStrips`) with the
    :func:`planar_patches` of the faces neither it nor an edge patch covers appended
    (:func:`merged_strips`)."""
    covered = edge_patch_faces(F, d, edge_patches) | (traced.face_patch >= 0)
    return merged_strips(traced, planar_patches(V, F, d, covered, settings))


def merged_strips(a, b):
    """One :class:`~pipeline.geometry.rulings.traced_strips.TracedStrips` holding the patches of ``a``
    then those of ``b`` (faces of ``b``'s patches renumbered after ``a``'s; a face covered by both stays
    with ``a``); ``allowed`` is either's, ``defect`` ``a``'s, the counters summed key by key."""
    take = (b.face_patch >= 0) & (a.face_patch < 0)
    face_patch = np.where(take, b.face_patch + len(a.patches), a.face_patch)
    face_strip = np.where(take, b.face_strip, a.face_strip)
    stats = dict(a.stats)
    for key, val in b.stats.items():
        stats[key] = stats.get(key, 0) + val
    allowed = a.allowed if b.allowed is None else (b.allowed if a.allowed is None else a.allowed | b.allowed)
    return dataclasses.replace(a, patches=list(a.patches) + list(b.patches), face_patch=face_patch, face_strip=face_strip,
                      spines=list(a.spines) + list(b.spines), stats=stats, allowed=allowed)


def strip_deviation_limit(V, F, settings: TraceSettings) -> float:
    """The largest distance of a strip from the mesh (mesh units): ``settings.max_deviation`` × the
    bounding-box diagonal, or (None) a quarter of the spacing (``settings.spacing``, else the mean edge
    length)."""
    if settings.max_deviation is not None:
        return settings.max_deviation * float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    return 0.25 * (settings.spacing or first_edge_mean(V, F))


def first_edge_mean(V, F) -> float:
    """The mean length of each face's first edge: the length scale ``h`` of the traced rulings (their
    default spacing)."""
    return float(np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean())


def traced_patches(V, F, d, edge_patches: list, settings: TraceSettings, covered: np.ndarray | None = None):
    """Patches of rulings traced over the :func:`traceable_faces` not ``covered (m,) bool`` already
    (:func:`~pipeline.geometry.rulings.traced_strips.trace_patches` with the one-ring ruling field,
    smoothed once); the result carries the faces it was allowed on and the angle defect used."""
    from pipeline.geometry.rulings import tracing as RT
    from pipeline.geometry.core.quantities import angle_defect
    from pipeline.geometry.rulings.traced_strips import trace_patches

    h = first_edge_mean(V, F)
    spacing = settings.spacing or h
    field = RT.face_ruling_field(V, F, smoothing=1)
    K = RT.concentrated_defect(F, angle_defect(V, F))      # seams: defects that stand out, not the noise
    allowed = traceable_faces(V, F, d, edge_patches, field, K, h, settings)
    if covered is not None:
        allowed &= ~covered
    res = trace_patches(V, F, allowed, field, spacing, rail_slope=settings.rail_slope,
                        min_length=settings.min_length, straightness_rel=settings.straightness,
                        refine_rounds=settings.refine_rounds, min_rulings=settings.min_rulings,
                        max_spines=settings.max_spines, max_strip_twist=settings.max_strip_twist,
                        max_ruling_turn=settings.max_turn, spine_gap=settings.spine_gap,
                        max_strip_deviation=strip_deviation_limit(V, F, settings), end_rulings=settings.end_rulings)
    res.stats["allowed_faces"] = int(allowed.sum())
    return dataclasses.replace(res, allowed=allowed, defect=K)


def edge_patch_faces(F, d, edge_patches: list) -> np.ndarray:
    """``(m,) bool``: the faces of the edge patches' strips."""
    inside = np.zeros(len(F), dtype=bool)
    for pa in edge_patches:
        inside |= np.isin(d.face_region, pa["strips"])
    return inside


def large_edge_patches(V, F, d, edge_patches: list, min_area_h2: float = 8.0) -> list:
    """The edge patches whose strips cover at least ``min_area_h2`` h² (``h`` the mean edge length; the
    size :func:`traceable_faces` asks of a planar region).  On an irregular triangulation of a smooth
    surface short chains of bent edges line up by chance into patches of one or two strips, a few h²
    each (at most 6.2 h² on a 31 k-face irregular cone), punching holes into the regions the field
    rulings need; a patch of an exact discrete developable is far larger."""
    from pipeline.geometry.core.quantities import face_areas

    h = float(np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean())
    area = np.bincount(d.face_region, weights=face_areas(V, F), minlength=len(d.region_is_strip))
    return [pa for pa in edge_patches if area[np.asarray(pa["strips"], np.int64)].sum() >= min_area_h2 * h * h]


def field_patches_outside(V, F, d, edge_patches: list, settings):
    """Patches of level-set rulings (:func:`pipeline.geometry.rulings.field_patches.field_patches`) over
    the faces no edge patch covers; ``settings`` a
    :class:`~pipeline.geometry.rulings.field_patches.FieldSettings`."""
    from pipeline.geometry.rulings.field_patches import field_patches

    res, _, _ = field_patches(V, F, ~edge_patch_faces(F, d, edge_patches), settings, d.dihedral_tol)
    res.stats["allowed_faces"] = int(res.allowed.sum())
    return res


def large_patches_only(res, V, F, min_area: float, planar: np.ndarray | None = None):
    """The patches of ``res`` (a :class:`~pipeline.geometry.rulings.traced_strips.TracedStrips`) whose
    faces cover at least ``min_area`` and lie at most half in the ``planar (m,) bool`` faces,
    renumbered in order; the faces of the others uncovered."""
    from pipeline.geometry.core.quantities import face_areas

    on = res.face_patch >= 0
    A = face_areas(V, F)
    area = np.bincount(res.face_patch[on], weights=A[on], minlength=len(res.patches))
    ok = area >= min_area
    if planar is not None:
        ok &= np.bincount(res.face_patch[on], weights=(A * planar)[on], minlength=len(res.patches)) <= 0.5 * area
    keep = np.flatnonzero(ok)
    new = np.full(len(res.patches) + 1, -1, np.int64)
    new[keep] = np.arange(len(keep))
    face_patch = new[res.face_patch]             # -1 stays -1 (the extra last entry)
    stats = {**res.stats, "patches": len(keep), "field_patches_dropped": len(res.patches) - len(keep)}
    return dataclasses.replace(res, patches=[res.patches[i] for i in keep], face_patch=face_patch,
                               face_strip=np.where(face_patch >= 0, res.face_strip, -1), stats=stats)


def field_then_traced_patches(V, F, d, edge_patches: list, trace: TraceSettings, field, min_area: float):
    """``(edge_patches, patches)`` of ``method: auto``: first the level-set patches of the faces outside
    the large edge patches (:func:`field_patches_outside`, :func:`large_edge_patches`) that cover at least
    ``min_area`` and lie mostly off the large planar regions (:func:`large_planar_regions`, whose
    :func:`planar_patches` are one per region; a field patch across the near-flat band of an inflection
    keeps it) (:func:`large_patches_only`); a field patch runs boundary to boundary of its region and
    its rulings never cross, but on a flowed mesh the regions are small (at most 32 h² on the bundled
    example), so there the tracer does better.  Edge patches on the faces of a kept field patch are
    dropped (short chance alignments of an irregular triangulation); then rulings are traced
    (:func:`traced_patches`) over the faces neither covers, and the two sets merged
    (:func:`merged_strips`, field patches first)."""
    planar = large_planar_regions(V, F, d, first_edge_mean(V, F))[d.face_region]
    kept = large_patches_only(field_patches_outside(V, F, d, large_edge_patches(V, F, d, edge_patches), field),
                              V, F, min_area, planar)
    covered = kept.face_patch >= 0
    # a loop over the edge patches (tens), each a mask over its strips' regions
    edge_patches = [pa for pa in edge_patches if not covered[np.isin(d.face_region, pa["strips"])].any()]
    traced = traced_patches(V, F, d, edge_patches, trace, covered=covered)
    stats = {"field_patches": len(kept.patches), "field_patches_dropped": kept.stats["field_patches_dropped"]}
    merged = merged_strips(dataclasses.replace(kept, stats=stats), traced)
    return edge_patches, dataclasses.replace(merged, allowed=traced.allowed | covered)


def patches_of(V, F, d, options):
    """``(edge_patches, traced)``: the patches of the strips stage's ``method`` (``options``: its config)
    over the strips ``d`` (:func:`~pipeline.geometry.rulings.edge_strips.extract_strips`).

    An edge patch is split where a strip twists past ``max_strip_twist_deg`` (the strips of an exact
    discrete developable are planar and never split; where residual bends were made flat the strips
    are twisted by design and split only where one folds over); ``auto`` and ``field`` keep the short
    ones only if they follow the surface's rulings (:func:`aligned_edge_patches`).  ``field``: the large
    edge patches and level-set patches elsewhere (:func:`field_patches_outside`); ``auto``: large field
    patches, then traced ones (:func:`field_then_traced_patches`; with ``field_patch_min_area`` None the
    tracing alone, as ``traced``); ``auto`` and ``traced`` with ``planar_patches`` also
    :func:`with_planar_patches`.  ``traced`` is None for ``edges``."""
    method = options.method
    max_twist = 90.0 if d.stats["edges_residual"] > 0 else options.max_strip_twist_deg
    edge_patches = split_twisted_patches(V, d, d.patches, np.radians(max_twist)) if method != "traced" else []
    if method in ("auto", "field") and edge_patches:
        edge_patches = aligned_edge_patches(V, F, d, edge_patches, np.radians(options.edge_alignment_deg))
    if method == "field":
        edge_patches = large_edge_patches(V, F, d, edge_patches)
        return edge_patches, field_patches_outside(V, F, d, edge_patches, field_settings_of(options))
    if method == "edges":
        return edge_patches, None
    trace = trace_settings_of(options)
    if method == "auto" and options.field_patch_min_area is not None:
        spacing = trace.spacing or first_edge_mean(V, F)
        edge_patches, traced = field_then_traced_patches(V, F, d, edge_patches, trace, field_settings_of(options),
                                                         options.field_patch_min_area * spacing ** 2)
    else:
        traced = traced_patches(V, F, d, edge_patches, trace)
    if options.planar_patches:
        traced = with_planar_patches(V, F, d, edge_patches, traced, field_settings_of(options))
    return edge_patches, traced
