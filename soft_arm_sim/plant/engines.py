"""Which engine integrates the plant: ``sim.engine: prb | mujoco | elastica``.

* ``prb`` — this project's integrator of eq. (1) (:class:`~soft_arm_sim.plant.integrator.Plant`);
* ``mujoco`` — the same arm in MuJoCo (:mod:`soft_arm_sim.plant.mujoco_plant`);
* ``elastica`` — a PyElastica Cosserat rod with the arm's parameters, seen through the
  PRB joints (:mod:`soft_arm_sim.plant.elastica_plant`).

Every engine has :class:`Plant`'s interface (``arm, h, publish_rate_hz, q, v, t,
step(tau), reset(), model_changed(), tip()``, :class:`Divergence` on ``sim.max_abs_q`` /
``sim.max_abs_v``). The engine keys are plant-side: the simulator declares them, the
controller does not (its model is the PRB's whatever integrates the plant).
"""
from __future__ import annotations

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.params import ConfigError, Param, resolve
from soft_arm_sim.plant.elastica_plant import ELASTICA_PARAMS, ElasticaPlant
from soft_arm_sim.plant.integrator import SIM_PARAMS, Plant
from soft_arm_sim.plant.mujoco_plant import MUJOCO_PARAMS, MujocoPlant

ENGINES = {'prb': Plant, 'mujoco': MujocoPlant, 'elastica': ElasticaPlant}
ENGINE_PARAMS = [
    Param('sim.engine', 'prb', 'plant engine: prb (this project\'s integrator of eq. (1)), mujoco, '
          'elastica (a Cosserat rod; lockstep and offline only)', choices=tuple(ENGINES)),
    *MUJOCO_PARAMS, *ELASTICA_PARAMS,
]
ENGINE_KEYS = frozenset(s.key for s in ENGINE_PARAMS)
#: engines slower than real time: the simulator node refuses them unless lockstep
NOT_REAL_TIME = ('elastica',)


def check_real_time(engine: str, lockstep: bool) -> None:
    """ConfigError (one line) for an engine slower than real time outside lockstep."""
    if engine in NOT_REAL_TIME and not lockstep:
        raise ConfigError(f'sim.engine: {engine} runs slower than real time: use lockstep: '
                          'true (or the offline runner)')


def without_engine(params: dict) -> dict:
    """``params`` without the plant-engine keys (what the controller and the PRB read)."""
    return {k: v for k, v in params.items() if k not in ENGINE_KEYS}


def make_plant(arm: ArmModel, params: dict) -> Plant:
    """The plant of ``sim.engine`` for ``arm``; ConfigError (one line) for a bad value."""
    p = resolve(SIM_PARAMS + ENGINE_PARAMS, params)
    cls, sim = ENGINES[p['sim.engine']], without_engine(params)
    if cls is Plant:
        return Plant(arm, sim)
    return cls(arm, sim, {k: p[k] for k in ENGINE_KEYS})


__all__ = ['ENGINES', 'ENGINE_KEYS', 'ENGINE_PARAMS', 'NOT_REAL_TIME', 'check_real_time',
           'make_plant', 'without_engine']
