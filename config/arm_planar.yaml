# Planar pseudo-rigid-body soft arm of the paper's Sec. IV and its synergy actuation.
# Shared by every node ("/**"): the simulator and the controller build the same model.
# Layered after defaults.yaml, before the experiment file (see defaults.yaml).
/**:
  ros__parameters:
    arm:
      type: planar
      n_links: 20               # N rigid links = n joints
      link_length: 0.05         # m (arm length 1 m)
      link_mass: 0.05           # kg (arm mass 1 kg), uniform thin rod: I = m l^2 / 12 about the COM
      stiffness: [0.05]         # K = 0.05 I, N m/rad (1 value: scalar I; n: diagonal; n*n: full)
      damping: [0.005]          # D = 0.005 I, N m s/rad
      gravity: [0.0, 0.0, 0.0]  # m/s^2: none, the arm lies on a plane
      link_radius: 0.01         # m, visualisation only
    synergy:                    # the controller computes sigma, the simulator applies tau = S sigma
      family: jacobian          # identity | jacobian | ramp | cosine | matrix
      q_bar: [0.07853981633974483]  # rad, pi/40 on every joint: S = J(q_bar)^T
/**/controller:
  ros__parameters:
    limits:
      sigma_max: 10.0           # |sigma_i| limit, N m (the circle: 0.65, the steps: 2.8)
