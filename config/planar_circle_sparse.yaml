# planar_circle with the sensors a soft arm carries (docs/estimation.md): no joint angles, a
# tip tracker (200 Hz, 0.1 mm) and four IMUs along the arm (1 kHz, 1 mrad, 0.01 rad/s); the
# controller reads the state estimator's output.
/**:
  ros__parameters:
    base_files: [defaults.yaml, arm_planar.yaml, planar_circle.yaml]  # layered before this file (loader only: the nodes ignore it)
/**/simulator:
  ros__parameters:
    sensing:
      suite: tip_imu            # joints | tip_imu
      tip_rate_hz: 200.0        # Hz, tip tracker rate
      noise_tip: 0.0001         # m, tip tracker noise per axis
      imu_links: [4, 9, 14, 19] # links carrying an IMU (0 at the base, 19 the last)
      imu_rate_hz: 1000.0       # Hz
      noise_imu_angle: 0.001    # rad, IMU orientation noise
      noise_imu_rate: 0.01      # rad/s, IMU angular-rate noise
      seed: 0
