# spot for a laser cutter (card or thin plywood): A3 landscape, kerf compensation, no tabs (edge-to-edge
# taping or gluing), engrave-by-colour layers (CUT red, SCORE blue, LABEL green). Same flow as default.yaml.
name: sheets_laser

coarsen:
  target_faces: 1500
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
  measure: angle_defect     # cut where |K| > epsilon rad: the intrinsic obstruction to flattening (the
  epsilon: 0.001            # develop snap leaves flat-but-bent stars with energy > 0; see stages/cut.py)

sheets:
  scale: {fit: 300, axis: longest}
  sheet: A3
  landscape: true
  margin: 5.0
  kerf: 0.15                          # outlines grow by kerf/2
  gap: 2.0                            # at least the kerf
  tabs: false
  crease_deg: 20.0                    # engrave/score creases only
