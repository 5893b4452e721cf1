# Approximate a scanned or organic shape by a nearby piecewise developable mesh.
# Coarsen to ~1.5k faces and flow long at that scale (the rough shape and the seam layout, thesis
# §7.3.2), 4-1 subdivide to ~6k and flow on (seams sharpen). That is the paper's flow; it leaves
# the developable pieces at |K| ~ 1e-3..1e-2 (DAF ~0.5, manifest: flow_daf). Then the seams are
# fixed: vertices whose cov energy is >= 0.007 or |K| >= 0.03, in connected groups of >= 5 (the curves
# the flow made). The hinge finish moves every other vertex so that its star is a hinge (face normals
# on one great circle, Theorem 7.1) and flat at once (Levenberg-Marquardt on both residuals, with the
# small-angle repair's flips and collapses letting edges follow the rulings), and a least-motion snap
# puts the nearly flat ones (|K| < 0.003) on K = 0 while the seams take up the curvature
# (Gauss-Bonnet): the curvature ends on the seam curves, not on isolated cones. The orientation
# penalty keeps faces from turning over (thin ears, tips); the fidelity term (both ways) only acts
# beyond 1 % of the diagonal. The snap alone after a polish round (finish: snap) reaches a higher
# DAF but crumples the stars it flattens (hinge-DAF 0.3 instead of 0.7; docs/decisions.md).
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
  fidelity_tolerance: 0.01
  seam_min_size: 5
  finish: hinge             # vertices off the seams made hinges and flat together (Levenberg–Marquardt)
  hinge_iterations: 200
  hinge_cg_iterations: 30
  snap_cutoff: 0.003        # then the nearly flat ones snapped onto K = 0
  snap_seam_energy: 0.007
  snap_seam_defect: 0.03
  snap_iterations: 40
  snap_max_move: 0.01

cut:
  measure: angle_defect     # cut where |K| > epsilon rad: the intrinsic obstruction to flattening (the
  epsilon: 0.001            # develop snap leaves flat-but-bent stars with energy > 0; see stages/cut.py)

strips:
  trace_max_deviation: 1.5e-3   # traced strips within 0.15 % of the diagonal of the mesh (0.3 mm at 200 mm)
