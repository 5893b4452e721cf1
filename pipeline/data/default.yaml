# devfab default run: the bundled example mesh through every available stage.
# The input is Keenan Crane's public-domain "spot" (pipeline/data/spot.obj); give another mesh
# with `devfab run --input MESH` or an `input:` line (relative to this file).
name: default

coarsen:
  target_faces: 1500        # the paper flowed 1-5k near-equilateral faces
  remesh_iterations: 8

develop:                    # thesis §7.3: flow coarse, then 4-1 subdivide and flow again
  rounds:
    - {energy: cov, optimizer: lbfgs, max_iterations: 200}
    - {energy: cov, optimizer: lbfgs, max_iterations: 200, subdivide_before: true}
  min_angle_deg: 3.0
