# Approximate a scanned or organic shape by a nearby piecewise developable mesh.
# Coarsen to ~1.5k faces and flow long at that scale (the rough shape and the seam layout, thesis
# §7.3.2), 4-1 subdivide to ~6k and flow on (seams sharpen). That is the paper's flow; it leaves
# the developable pieces at |K| ~ 1e-3..1e-2 (DAF ~0.5, manifest: flow_daf). Then the seams are
# fixed: vertices whose cov energy is >= 0.007 or |K| >= 0.03, in connected groups of >= 5 (the curves
# the flow made). The hinge finish moves every other vertex so that its star is a hinge (face normals
# on one great circle, Theorem 7.1) and flat at once (Levenberg-Marquardt on both residuals, with the
# small-angle repair's flips and collapses letting edges follow the rulings), while the seam vertices
# with |K| < 0.003 are pulled flat too, so a seam's curvature gathers on its cones. Where the fidelity
# band holds vertices short of flat-and-hinged, the worst of each such cluster is released as a new
# cone and the finish runs 200 steps more (manifest: hinge_released). The orientation penalty keeps
# faces from turning over (thin ears, tips); the fidelity term (both ways) only acts beyond 0.9 % of
# the diagonal, so the Hausdorff distance ends under 1 %. A least-motion snap (snap_cutoff) is off:
# after this finish it crumples stars and adds distance (docs/decisions.md).
name: approximate

coarsen:
  target_faces: 1500
  remesh_iterations: 8

develop:
  rounds:
    - {energy: cov, optimizer: lbfgs, max_iterations: 300}
    - {energy: cov, optimizer: lbfgs, max_iterations: 200, subdivide_before: true}
  min_angle_deg: 3.0
  orientation_weight: 10
  orientation_limit_deg: 60
  fidelity: 1.0e+7
  fidelity_tolerance: 0.009   # the pull's free band: the Hausdorff distance ends just above it, under 1 %
  seam_min_size: 5
  finish: hinge             # vertices off the seams made hinges and flat together (Levenberg–Marquardt)
  hinge_iterations: 200
  hinge_cg_iterations: 30
  hinge_flat_seam_cutoff: 0.003   # seam vertices with |K| < 0.003 pulled flat too: the curvature gathers on cones
  hinge_release_iterations: 200   # then the worst stuck vertex of each cluster becomes a cone, 200 steps more
  snap_seam_energy: 0.007   # the seams: last-round energy >= 0.007 or |K| >= 0.03, in groups of >= 5
  snap_seam_defect: 0.03

cut:
  measure: angle_defect     # cut where |K| > epsilon rad: the intrinsic obstruction to flattening (the
  epsilon: 0.001            # flat-but-bent stars keep energy > 0, so the energy is no seam test; see stages/cut.py)

strips:
  trace_max_deviation: 1.5e-3   # traced strips within 0.15 % of the diagonal of the mesh (0.3 mm at 200 mm)
