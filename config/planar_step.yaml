# Step targets: the planar arm from rest at q = 0 to four fixed targets held 10 s each;
# every jump restarts the ideal transient (26) of K_p = I, K_d = sqrt(2) I (defaults.yaml).
# Layered on its base_files (see defaults.yaml), in this order:
#   --params-file defaults.yaml --params-file arm_planar.yaml --params-file planar_step.yaml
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
      type: steps               # piecewise-constant targets
      times: [0.0, 10.0, 20.0, 30.0]   # s, when each target starts
      points: [0.6, 0.4,  0.3, 0.7,  -0.2, 0.6,  0.7, -0.3]   # m, (x, y) per step
/**/experiment:
  ros__parameters:
    experiment:
      duration_s: 40.0          # s
/**/recorder:
  ros__parameters:
    experiment: planar_step        # stored in the bag's provenance: soft-arm-analyze finds the experiment of a recorder started by hand
