# Experiment 1: the planar arm tracks the circle (27) for 60 s from rest at q = 0.
# Layered on its base_files (see defaults.yaml), in this order:
#   --params-file defaults.yaml --params-file arm_planar.yaml --params-file planar_circle.yaml
/**:
  ros__parameters:
    base_files: [defaults.yaml, arm_planar.yaml]  # layered before this file (loader only: the nodes ignore it)
/**/controller:
  ros__parameters:
    sampling:
      correct: false            # the planar arm is exact enough without (steady 0.095 mm; tick 47 instead of 66 us)
/**/trajectory:
  ros__parameters:
    trajectory:
      type: harmonic            # (27): x_d = [0.75 + 0.25 sin t, 0.2 + 0.2 cos t] m
      center: [0.75, 0.2]       # m
      sin_amplitude: [0.25, 0.0]  # m
      cos_amplitude: [0.0, 0.2]   # m
      omega: 1.0                # rad/s
/**/experiment:
  ros__parameters:
    experiment:
      duration_s: 60.0          # s
/**/recorder:
  ros__parameters:
    experiment: planar_circle        # stored in the bag's provenance: soft-arm-analyze finds the experiment of a recorder started by hand
