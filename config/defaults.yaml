# Defaults shared by every experiment: the plant and control rates, the simulator's
# integrator, the controller's numerics (the paper's Sec. IV gains), the trajectory's sampling.
# Layered first. An experiment file lists its base files in base_files and states only what
# differs; the ROS user passes the files in this order (later files override earlier ones):
#   ros2 run soft_arm simulator --ros-args --params-file defaults.yaml \
#       --params-file arm_planar.yaml --params-file planar_circle.yaml
# Sections are "/**" (every node) or "/**/<node>" (that node in any namespace). rcl applies
# every "/**" section before the node sections, whatever the file: a key lives in "/**" or in
# a node's section, in every file alike.
/**:
  ros__parameters:
    sim:                        # every node: the simulator runs them, the controller predicts the held period with them
      step_s: 0.001             # s, plant step
      publish_rate_hz: 1000.0   # Hz, joint_states rate = control rate (one sigma per state)
      integrator: ros2          # ros2 (2nd order, L-stable) | euler (linearly implicit, 1st order)
/**/simulator:
  ros__parameters:
    sim:
      initial_q: [0.0]          # rad: straight rest pose (a kinematic singularity of the tip)
/**/controller:
  ros__parameters:
    gains:
      kp: [1.0]                 # K_p = I, 1/s^2 (Sec. IV and V)
      kd: [1.4142135623730951]  # K_d = sqrt(2) I, 1/s (Sec. IV)
    singularity:
      ratio: 0.002              # damping starts below s_min/s_max = 0.002 of J B^-1 S (straight arm)
      damping: 0.01             # lambda_max / s_max at the exact singularity
    reach:
      clamp_ratio: 0.995        # R = 0.995 m: the target radius is saturated smoothly below R
      blend_m: 0.02             # m, width of the C2 saturation (identity below R - 0.02 m)
    limits:                     # applied to what goes out (soft_arm_control/core/limits.py); 0: none
      sigma_max: 0.0            # |sigma_i| limit, by a common factor (N m planar, N spatial: see the arm files)
      tau_max: 0.0              # N m, |tau_j| = |(S sigma)_j| limit per joint, by a common factor
      tip_speed_max: 1.0        # m/s, the feedback asks the tip for no more (the circles: 0.25-0.3 m/s)
      tip_accel_max: 10.0       # m/s^2, commanded tip acceleration (the circles: < 2.4 m/s^2)
    supervisor:                 # watches the loop, degrades in steps (soft_arm_control/core/supervisor.py)
      enabled: true
      error_margin_m: 0.05      # m, |e - e_ideal(26)| above this ...
      error_time_s: 0.5         # s, ... for this long ...
      error_growth: 1.5         # ... and grown by this factor while |e| grew: one level down (frozen, nominal, hold)
      saturated_time_s: 0.5     # s, sigma at its limit this long: one level down
      bounds_fraction: 0.8      # a joint beyond 0.8 of sim.max_abs_q / max_abs_v ...
      max_joint_speed_rad_s: 20.0  # rad/s, ... or faster than this: hold at once (the shipped runs: < 0.5)
      recover_s: 2.0            # s, hold: back to nominal after the tip was calm this long
      calm_speed_m_s: 0.01      # m/s, hold: calm below this tip speed
      max_recoveries: 3         # hold: returns to nominal at most this many times
      hold_damping: 10.0        # hold: synergy-space damping, x the mean joint damping
    sampling:
      hold_s: -1.0              # s, sigma is held (zero-order hold) for this period, predicted; -1: the control period 1/sim.publish_rate_hz; 0: continuous law
      correct: true             # correct the prediction by the plant's own map at the first sigma (one more aba per tick)
      substeps: 1               # prediction steps per plant step sim.step_s; 1: the plant's own map; e.g. 20: the continuous plant (another engine, docs/plants.md)
      horizon_s: -1.0           # s, sigma solved for the task velocity at this horizon (bandwidth shaping); -1: the hold
    adaptation:                 # online identification of K, D, link inertia, synergy gains (README "Robust exactness")
      enabled: true             # false: the paper's law on the nominal model
      estimate: [stiffness, damping, links, gain]  # parameter groups identified
      links: per_link           # per_link: one density scale per link | uniform: one for the arm
      startup_s: 0.005          # s, start-up: a node (sample) every control period ...
      startup_refit_s: 0.002    # s, ... and the first refit at 2 ms (the inertia, from the start's accelerations)
      startup_memory_s: 1.0     # s, forgetting of the start-up's short-window samples (their velocity noise is amplified by 1/T)
      sample_every: 10          # then a node (window boundary, sample) every 10 control periods ...
      window_s: 0.5             # s, ... each sample eq. (1) integrated over the last 0.5 s (momentum form, no q-double-dot)
      refit_s: 0.05             # s, ... and a refit every 50 ms
      memory_s: 60.0            # s, forgetting time constant of the data
      prior_Nm: 0.0002          # N m, weight of the nominal model: a 100 % change costs as much as this residual (one joint, one sample)
      prior_rel: 0.1            # the prior also weighs the data's own noise (mean squared residual) / 0.1^2
      bounds: [0.2, 5.0]        # estimates stay within [0.2, 5] x nominal
      max_step: 0.1             # largest change of any estimate per applied refit (relative to nominal)
      validation_window_s: 0.01 # s, held-out windows (data after the candidate's fit), disjoint
      validation_z: 4.0         # applied only if better than the model in force by 4 (normal) standard errors ...
      validation_ratio: 1.0     # ... and its held-out residual at most 1.0 x the model in force's
      validation_s: 2.0         # s, a candidate not significantly better within this long is refused
      min_excitation: 100.0     # the new data must weigh the change at least 100 x as much as the prior
/**/estimator:
  ros__parameters:
    estimator:                  # the state estimator before the law (docs/estimation.md); started when sensing is not exact full state
      enabled: auto             # auto (when sensing is not exact full state) | true | false
      host: controller          # controller (in the controller's process) | node (the estimator node)
      accel_noise: 0.003        # rad/s^2/sqrt(Hz), white joint acceleration the model misses (process noise)
      initial_std_q: 0.01       # rad, std of the initial joint angles (at rest, sim.initial_q)
      initial_std_v: 0.01       # rad/s, std of the initial joint velocities
      jacobian_every: 10        # relinearise the transition every 10 control periods
      history: 50               # states kept to apply late samples at their stamps
/**/trajectory:
  ros__parameters:
    trajectory:
      sample_period_s: 0.0      # s, targets sampled every Δ and carried to each state (soft-arm-launch: 0.01); 0: x_d at every state, as the paper
