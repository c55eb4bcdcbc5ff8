# planar_circle with noisy joint sensors (docs/estimation.md): every joint angle read with
# 1e-4 rad and every velocity with 1e-2 rad/s of white noise; the controller reads the
# state estimator's output (estimator.enabled: auto), not the sensors.
/**:
  ros__parameters:
    base_files: [defaults.yaml, arm_planar.yaml, planar_circle.yaml]  # layered before this file (loader only: the nodes ignore it)
/**/simulator:
  ros__parameters:
    sensing:
      noise_q: 0.0001           # rad, std of the white noise on each measured joint angle
      noise_v: 0.01             # rad/s, std of the white noise on each measured joint velocity
      seed: 0                   # the noise of state k depends on (seed, k) only
