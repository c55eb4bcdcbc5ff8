# Step targets: the planar arm from rest at q = 0 to four fixed targets held 10 s each;
# every jump restarts the ideal transient (26) of K_p = I, K_d = sqrt(2) I.
# Layer after the arm file: --params-file config/arm_planar.yaml --params-file config/planar_step.yaml
/**:
  ros__parameters:
    arm_file: arm_planar.yaml   # the arm this experiment runs on (layered first)
    synergy:                    # shared: the controller computes sigma, the simulator applies tau = S sigma
      family: jacobian          # identity | jacobian | ramp | cosine | matrix
      q_bar: [0.07853981633974483]  # rad, pi/40 on every joint: S = J(q_bar)^T
simulator:
  ros__parameters:
    sim:
      integrator: ros2          # ros2 (2nd order, L-stable) | euler (linearly implicit, 1st order)
      step_s: 0.001             # s, plant step
      publish_rate_hz: 1000.0   # Hz, joint_states rate = control rate (one sigma per state)
      initial_q: [0.0]          # rad: straight rest pose (a kinematic singularity of the tip)
controller:
  ros__parameters:
    gains:
      kp: [1.0]                 # K_p = I, 1/s^2 (Sec. IV)
      kd: [1.4142135623730951]  # K_d = sqrt(2) I, 1/s
    singularity:
      ratio: 0.002              # damping starts below s_min/s_max = 0.002 of J B^-1 S (straight arm)
      damping: 0.01             # lambda_max / s_max at the exact singularity
    reach:
      clamp_ratio: 0.995        # R = 0.995 m: the target radius is saturated smoothly below R
      blend_m: 0.02             # m, width of the C2 saturation (identity below R - 0.02 m)
    limits:
      sigma_max: 0.0            # |sigma_i| limit; 0: none
    sampling:
      hold_s: -1.0              # s, sigma is held (zero-order hold) for this period, predicted; -1: the control period 1/sim.publish_rate_hz; 0: continuous law
      correct: false            # plant-map correction of the prediction (one more aba per tick); the planar arm is exact enough without
trajectory:
  ros__parameters:
    trajectory:
      sample_period_s: 0.0      # s, targets sampled every Δ and carried to each state (soft-arm-launch: 0.01); 0: x_d at every state, as the paper
      type: steps               # piecewise-constant targets
      times: [0.0, 10.0, 20.0, 30.0]   # s, when each target starts
      points: [0.6, 0.4,  0.3, 0.7,  -0.2, 0.6,  0.7, -0.3]   # m, (x, y) per step
experiment:
  ros__parameters:
    experiment:
      duration_s: 40.0          # s
