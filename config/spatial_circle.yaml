# Experiment 3: the spatial arm under gravity tracks the circle (29) for 60 s from rest at q = 0,
# with the paper's gains K_p = I, K_d = 10 I (Sec. V). The ideal error (26) from the straight
# pose then decays with a ~10 s time constant (1 cm only after ~37 s): see README.
# Layered on its base_files (see defaults.yaml), in this order:
#   --params-file defaults.yaml --params-file arm_spatial.yaml --params-file spatial_circle.yaml
/**:
  ros__parameters:
    base_files: [defaults.yaml, arm_spatial.yaml]  # layered before this file (loader only: the nodes ignore it)
/**/controller:
  ros__parameters:
    gains:
      kd: [10.0]                # K_d = 10 I, 1/s (Sec. V; K_p = I from defaults.yaml)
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
    experiment: spatial_circle        # stored in the bag's provenance: soft-arm-analyze finds the experiment of a recorder started by hand
