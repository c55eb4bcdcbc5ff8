# Experiment 3: the spatial arm under gravity tracks the circle (29) for 60 s from rest at q = 0,
# with the paper's gains K_p = I, K_d = 10 I (Sec. V). The ideal error (26) from the straight
# pose then decays with a ~10 s time constant (1 cm only after ~37 s): see README.
/**:
  ros__parameters:
    arm_file: arm_spatial.yaml  # the arm this experiment runs on (layered first)
    synergy:                    # shared: the controller computes sigma, the simulator applies tau = S sigma
      family: jacobian          # S = J(q_bar)^T (n x 3), Sec. V
      q_bar: [0.07853981633974483, -0.008726646259971648]  # rad: pi/40 on the first joint of a segment, -pi/360 on the second
simulator:
  ros__parameters:
    sim:
      integrator: ros2          # ros2 (2nd order, L-stable) | euler
      step_s: 0.001             # s, plant step
      publish_rate_hz: 1000.0   # Hz, joint_states rate = control rate
      initial_q: [0.0]          # rad: straight, horizontal rest pose
controller:
  ros__parameters:
    gains:
      kp: [1.0]                 # K_p = I, 1/s^2 (Sec. V)
      kd: [10.0]                # K_d = 10 I, 1/s (Sec. V)
    singularity:
      ratio: 0.002              # damping starts below s_min/s_max = 0.002 of J B^-1 S
      damping: 0.01             # lambda_max / s_max at the exact singularity
    reach:
      clamp_ratio: 0.995        # R = 0.995 m
      blend_m: 0.02             # m
    limits:
      sigma_max: 0.0            # |sigma_i| limit, N; 0: none
    sampling:
      hold_s: -1.0              # s, sigma is held (zero-order hold) for this period, predicted; -1: the control period 1/sim.publish_rate_hz; 0: continuous law
      correct: true             # plant-map correction of the prediction (one more aba per tick): gravity moves over the hold
trajectory:
  ros__parameters:
    trajectory:
      sample_period_s: 0.0      # s, targets sampled every Δ and carried to each state (soft-arm-launch: 0.01); 0: x_d at every state, as the paper
      type: harmonic            # (29): x_d = [0.7, 0.3 cos t, 0.3 sin t] m
      center: [0.7, 0.0, 0.0]   # m
      sin_amplitude: [0.0, 0.0, 0.3]  # m
      cos_amplitude: [0.0, 0.3, 0.0]  # m
      omega: 1.0                # rad/s
experiment:
  ros__parameters:
    experiment:
      duration_s: 60.0          # s
