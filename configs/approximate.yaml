# Approximate a scanned or organic shape by a nearby piecewise developable mesh.
# Coarsen to ~1.5k faces and flow long at that scale (the rough shape and the seam layout, thesis
# §7.3.2), 4-1 subdivide to ~6k and flow on (seams sharpen). That is the paper's flow; it leaves
# the developable pieces at |K| ~ 1e-3..1e-2 (DAF ~0.5, manifest: flow_daf). Then the seams are
# fixed: vertices whose cov energy is >= 0.007 or |K| >= 0.03, in connected groups of >= 5 (the curves
# the flow made). A polishing round adds a smoothed |K| penalty on every other vertex (seams exempt),
# and a least-motion snap puts every non-seam vertex on K = 0 while the seams take up the curvature
# (Gauss-Bonnet): the curvature ends on the seam curves, not on isolated cones. The orientation
# penalty keeps faces from turning over (thin ears, tips); the fidelity term (both ways) only acts
# beyond 1 % of the diagonal.
name: approximate

coarsen:
  target_faces: 1500
  remesh_iterations: 8

develop:
  rounds:
    - {energy: cov, optimizer: lbfgs, max_iterations: 300}
    - {energy: cov, optimizer: lbfgs, max_iterations: 400, subdivide_before: true}
    - {energy: cov, optimizer: lbfgs, max_iterations: 100, defect_weight: 10, defect_cutoff: 1.0,
       defect_smoothing: 1.0e-4, seam_energy: 0.007, seam_defect: 0.03}
  min_angle_deg: 3.0
  orientation_weight: 10
  orientation_limit_deg: 60
  fidelity: 1.0e+7
  fidelity_tolerance: 0.01
  seam_min_size: 5
  snap_cutoff: 1.0
  snap_seam_energy: 0.007
  snap_seam_defect: 0.03
  snap_iterations: 40
  snap_max_move: 0.01

cut:
  measure: angle_defect     # cut where |K| > epsilon rad: the intrinsic obstruction to flattening (the
  epsilon: 0.001            # develop snap leaves flat-but-bent stars with energy > 0; see stages/cut.py)
