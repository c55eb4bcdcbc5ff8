# Spatial pseudo-rigid-body soft arm of the paper's Sec. V and its synergy actuation.
# Shared by every node ("/**"): the simulator and the controller build the same model.
# Layered after defaults.yaml, before the experiment file (see defaults.yaml).
/**:
  ros__parameters:
    arm:
      type: spatial
      n_links: 20               # N segments, two joints each: n = 40
      link_length: 0.05         # m (arm length 1 m)
      link_mass: 0.05           # kg, uniform thin rod: I = m l^2 / 12 about the COM
      stiffness: [5.0]          # K = 5 I (40x40; the paper's "I in R^3x3" is a typo), N m/rad
      damping: [1.0]            # D = 1 I, N m s/rad
      gravity: [0.0, 0.0, -9.81]  # m/s^2 along -z
      joint_order: pitch_first  # pitch_first | yaw_first: joint order within a segment
      link_radius: 0.01         # m, visualisation only
    synergy:                    # the controller computes sigma, the simulator applies tau = S sigma
      family: jacobian          # S = J(q_bar)^T (n x 3), Sec. V
      q_bar: [0.07853981633974483, -0.008726646259971648]  # rad: pi/40 on the first joint of a segment, -pi/360 on the second
/**/controller:
  ros__parameters:
    limits:
      sigma_max: 200.0           # |sigma_i| limit, N (the circle, paper gains: 31)
