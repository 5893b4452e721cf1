# devfab default run: the bundled example mesh through every available stage.
# The input is Keenan Crane's public-domain "spot" (pipeline/data/spot.obj); give another mesh
# with `devfab run --input MESH` or an `input:` line (relative to this file).
# The develop schedule is the one of configs/approximate.yaml (see the comments there).
name: default

coarsen:
  target_faces: 1500        # the paper flowed 1-5k near-equilateral faces
  remesh_iterations: 8

develop:                    # thesis §7.3: flow coarse, 4-1 subdivide, flow again, then polish
  rounds:
    - {energy: cov, optimizer: lbfgs, max_iterations: 60}
    - {energy: cov, optimizer: lbfgs, max_iterations: 300, subdivide_before: true}
    - {energy: cov, optimizer: lbfgs, max_iterations: 200, defect_weight: 1000, defect_cutoff: 0.05}
  min_angle_deg: 3.0
  orientation_weight: 10
  orientation_limit_deg: 60
  fidelity: 1.0e+7
  fidelity_tolerance: 0.01
  snap_cutoff: 0.01
  snap_iterations: 30

cut:
  epsilon: 0.01             # seam tolerance on the per-vertex energy (paper: smaller for paper, larger for leather)

sheets:
  scale: {fit: 200}         # the model's longest extent becomes 200 mm
  sheet: A3                 # the largest pieces of a 200 mm spot do not fit on A4
