"""The arm of eq. (1) integrated by MuJoCo instead of this project's integrator.

``sim.engine: mujoco``: the MJCF is written from the same Pinocchio model the PRB plant
and the controller use (:class:`~soft_arm_sim.arm.arm_model.ArmModel`): one body per
massive link carrying its joints (the spatial arm's two hinges of a segment share the
link's body: they sit at the same point), the joint placements, hinge axes and link
inertias of the URDF, the diagonal K and D as each hinge's ``stiffness`` and ``damping``
(spring reference 0), gravity ``arm.gravity``, no contacts. τ = S σ enters as generalised
joint forces (``qfrc_applied``), held over the plant step ``sim.step_s``, which MuJoCo
divides into ``sim.mujoco_step_s`` steps of ``sim.mujoco_integrator``. The state read back
is MuJoCo's (qpos, qvel) — the same coordinates as the PRB's q, q̇ (one hinge per joint,
model order) — and the tip is h(q), eq. (2).

``sim.mujoco_link_inertia: lumped`` gives each link the rotational inertia of half its
mass at either end (m l²/4 about the centre instead of m l²/12): the chain a rod of one
element per link carries (:mod:`soft_arm_sim.plant.elastica_plant`).
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.params import ConfigError, Param
from soft_arm_sim.plant.integrator import Plant

MUJOCO_PARAMS = [
    Param('sim.mujoco_integrator', 'implicitfast', 'mujoco: integrator (implicitfast / implicit / '
          'Euler: damping implicit; RK4 explicit, the planar arm only at 0.1 ms)',
          choices=('implicitfast', 'implicit', 'Euler', 'RK4')),
    Param('sim.mujoco_step_s', 1e-4, 'mujoco: MuJoCo time step, s (sim.step_s must be a whole '
          'number of them)', lo=1e-7, hi=0.1),
    Param('sim.mujoco_link_inertia', 'link', 'mujoco: link inertia about its centre: link (the '
          'URDF\'s, m l²/12) or lumped (half the mass at each end, m l²/4)',
          choices=('link', 'lumped')),
]

MIN_INERTIA = 1e-12     # kg·m², floor of a principal inertia (the thin rod's axial one is 0)
AXIS = {'RX': (1.0, 0.0, 0.0), 'RY': (0.0, 1.0, 0.0), 'RZ': (0.0, 0.0, 1.0)}


def _vec(v) -> str:
    return ' '.join(repr(float(x)) for x in v)


def arm_mjcf(arm: ArmModel, integrator: str = 'implicitfast', step_s: float = 1e-4,
             link_inertia: str = 'link') -> str:
    """MJCF of ``arm`` (its Pinocchio model as it stands: K, D and link inertias included).

    Raises ConfigError for a full (non-diagonal) K or D (MuJoCo's joint springs and
    dampers are per joint) or a massless body with an offset (no link to carry it)."""
    if arm._kd is None:
        raise ConfigError('sim.engine: mujoco needs diagonal arm.stiffness and arm.damping')
    K, D = arm._kd
    model = arm.model
    g = model.gravity.linear
    parts = ['<mujoco model="soft_arm">', '<compiler angle="radian"/>',
             f'<option timestep="{step_s!r}" integrator="{integrator}" gravity="{_vec(g)}">'
             '<flag contact="disable"/></option>', '<worldbody>']
    depth, joints = 0, []
    for j in range(1, model.njoints):
        if model.parents[j] != j - 1:
            raise ConfigError('sim.engine: mujoco builds serial chains only')
        kind = model.joints[j].shortname().replace('JointModel', '')
        if kind not in AXIS:
            raise ConfigError(f'sim.engine: mujoco: joint type {kind} is not a hinge about an axis')
        placement = model.jointPlacements[j]
        if joints and not placement.isIdentity():
            raise ConfigError('sim.engine: mujoco: a massless link with an offset')
        if not joints:                                   # a new body at this joint's placement
            quat = pin.Quaternion(placement.rotation)
            parts.append(f'<body name="body_{j}" pos="{_vec(placement.translation)}" '
                         f'quat="{_vec([quat.w, quat.x, quat.y, quat.z])}">')
            depth += 1
        i = j - 1                                        # dof index (one per hinge)
        joints.append(f'<joint name="{model.names[j]}" type="hinge" axis="{_vec(AXIS[kind])}" '
                      f'stiffness="{float(K[i])!r}" damping="{float(D[i])!r}" springref="0"/>')
        inertia = model.inertias[j]
        if inertia.mass <= 0:
            continue                                     # the next hinge shares the body
        I_c = inertia.inertia * (3.0 if link_inertia == 'lumped' else 1.0)
        I_c = I_c + np.diag(np.maximum(MIN_INERTIA - np.diag(I_c), 0.0))
        full = [I_c[0, 0], I_c[1, 1], I_c[2, 2], I_c[0, 1], I_c[0, 2], I_c[1, 2]]
        parts += joints + [f'<inertial pos="{_vec(inertia.lever)}" mass="{float(inertia.mass)!r}" '
                           f'fullinertia="{_vec(full)}"/>']
        joints = []
    if joints:
        raise ConfigError('sim.engine: mujoco: the last joint carries no link')
    parts += ['</body>'] * depth + ['</worldbody>', '</mujoco>']
    return '\n'.join(parts) + '\n'


class MujocoPlant(Plant):
    """:class:`~soft_arm_sim.plant.integrator.Plant`'s interface on MuJoCo: ``step(tau)``
    holds τ (N·m) over ``h`` = ``sim.step_s``; q, q̇ are MuJoCo's qpos, qvel (rad, rad/s).

    Parameters
    ----------
    arm : ArmModel
        The plant's arm (its K, D, link inertias and gravity are MuJoCo's).
    params : dict
        ``sim.*`` of :data:`~soft_arm_sim.plant.integrator.SIM_PARAMS` (validated).
    engine : dict
        The resolved :data:`MUJOCO_PARAMS`.
    """

    def __init__(self, arm: ArmModel, params: dict, engine: dict):
        import mujoco
        self._mj = mujoco
        self.integrator = engine['sim.mujoco_integrator']
        self.mj_step_s = engine['sim.mujoco_step_s']
        self.link_inertia = engine['sim.mujoco_link_inertia']
        super().__init__(arm, params)
        n = int(round(self.h / self.mj_step_s))
        if n < 1 or abs(n * self.mj_step_s - self.h) > 1e-9 * self.h:
            raise ConfigError(f'sim.mujoco_step_s = {self.mj_step_s} s: sim.step_s = {self.h} s '
                              'must be a whole number of them')
        self.nstep = n

    def _build(self) -> None:
        mj = self._mj
        self.mjcf = arm_mjcf(self.arm, self.integrator, self.mj_step_s, self.link_inertia)
        self.mj_model = mj.MjModel.from_xml_string(self.mjcf)
        self.mj_data = mj.MjData(self.mj_model)
        assert self.mj_model.nv == self.arm.n, 'MJCF dof count differs from the arm'

    def _set_h(self, h: float) -> None:          # (re)build the MJCF from the arm's K, D, inertia
        q, v, t = getattr(self, 'q', None), getattr(self, 'v', None), getattr(self, 't', 0.0)
        self._build()
        if q is not None:
            self._load(q, v)
            self.t = t

    def _load(self, q: np.ndarray, v: np.ndarray) -> None:
        d = self.mj_data
        self._mj.mj_resetData(self.mj_model, d)
        d.qpos[:], d.qvel[:] = q, v
        self._mj.mj_forward(self.mj_model, d)

    def reset(self, q: np.ndarray | None = None, v: np.ndarray | None = None) -> None:
        super().reset(q, v)
        self._load(self.q, self.v)

    def step(self, tau: np.ndarray) -> None:
        """Advance (q, q̇) by ``h`` under the constant joint forces ``tau`` (N·m)."""
        d = self.mj_data
        d.qfrc_applied[:] = tau
        self._mj.mj_step(self.mj_model, d, nstep=self.nstep)
        self.q, self.v = d.qpos.copy(), d.qvel.copy()
        self.t += self.h
        self.steps += 1
        self.check()


__all__ = ['MUJOCO_PARAMS', 'MujocoPlant', 'arm_mjcf']
