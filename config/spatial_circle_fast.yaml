# Experiment 3, fast gains: as spatial_circle but K_d = 2 I (K_p = I, critically damped,
# double pole at -1 1/s): the ideal error (26) from the straight pose is below 1 cm after
# 5.8 s (ideal RMS 0.064 m), the paper's "acquired after ~7 s". Documented alternative gains (README).
# Layered on its base_files (see defaults.yaml), in this order:
#   --params-file defaults.yaml --params-file arm_spatial.yaml --params-file spatial_circle_fast.yaml
/**:
  ros__parameters:
    base_files: [defaults.yaml, arm_spatial.yaml]  # layered before this file (loader only: the nodes ignore it)
/**/controller:
  ros__parameters:
    gains:
      kd: [2.0]                 # K_d = 2 I, 1/s (critically damped; the paper: 10 I)
/**/trajectory:
  ros__parameters:
    trajectory:
      type: harmonic            # (29): x_d = [0.7, 0.3 cos t, 0.3 sin t] m
      center: [0.7, 0.0, 0.0]   # m
      sin_amplitude: [0.0, 0.0, 0.3]  # m
      cos_amplitude: [0.0, 0.3, 0.0]  # m
      omega: 1.0                # rad/s
/**/experiment:
  ros__parameters:
    experiment:
      duration_s: 60.0          # s
/**/recorder:
  ros__parameters:
    experiment: spatial_circle_fast        # stored in the bag's provenance: soft-arm-analyze finds the experiment of a recorder started by hand
