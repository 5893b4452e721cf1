# devfab default run: the bundled example mesh through every available stage.
# The input is Keenan Crane's public-domain "spot" (pipeline/data/spot.obj); give another mesh
# with `devfab run --input MESH` or an `input:` line (relative to this file).
# The develop schedule is the one of configs/approximate.yaml (see the comments there).
name: default

coarsen:
  target_faces: 1500        # the paper flowed 1-5k near-equilateral faces
  remesh_iterations: 8

develop:                    # thesis §7.3: flow coarse long, 4-1 subdivide, flow again; then fix the seams, make hinges, release cones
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

sheets:
  scale: {fit: 200}         # the model's longest extent becomes 200 mm
  sheet: A3                 # the largest pieces of a 200 mm spot do not fit on A4
