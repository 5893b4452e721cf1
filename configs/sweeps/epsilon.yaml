# Seam tolerance sweep in the spirit of thesis Figure 7.17: how the seam tolerance epsilon (a proxy
# for material stiffness: paper wants a small epsilon, leather tolerates a large one) trades seam
# length and piece count against the scale distortion of the flattened pieces. The base config
# thresholds |angle defect| (cut.measure: angle_defect), so epsilon is in radians.
#
#   devfab sweep configs/sweeps/epsilon.yaml            # LocalCluster, 2 workers
#   devfab sweep configs/sweeps/epsilon.yaml --scheduler tcp://host:8786
#
# Only the cut stage and those after it depend on epsilon, so coarsen, develop, strips and milling
# run once and are shared by all four variants (see sweep.html, "Stage tasks").
name: epsilon
base: ../default.yaml        # the bundled example (spot) with the default schedule
grid:
  cut.epsilon: [0.03, 0.01, 0.003, 0.001]
