"""Experiment files: the merged, namespaced parameters of every node of an experiment.

An experiment is ``config/NAME.yaml`` plus the files it names (the arm, ``defaults.yaml``);
:func:`load_experiment` merges the sections of the experiment, trajectory, simulator and
controller nodes into one flat dict (``gains.kp``, ``sim.step_s``, …), the form the
offline runner, the stack's launcher and the bag analysis all start from.
"""
from __future__ import annotations

from soft_arm_sim.arm.arm_model import PLANT_KEY, plant_params
from soft_arm_sim.config.param_files import experiment_params
from soft_arm_sim.config.params import Param

EXPERIMENT_PARAMS = [Param('experiment.duration_s', 60.0, 'run length, s', lo=0.0, hi=1e6),
                     Param('experiment.name', '', 'experiment name (set by the loader)')]


KINEMATIC_KEYS = ('arm.type', 'arm.n_links', 'arm.link_length', 'arm.joint_order')


def load_experiment(name: str, overrides: dict | None = None, plant: dict | None = None) -> dict:
    """Merged, namespaced parameters of every component of experiment ``name``;
    ``plant``: overrides of the simulated arm only (kept under ``params['plant']``)."""
    merged: dict = {}
    for node in ('experiment', 'trajectory', 'simulator', 'controller', 'estimator'):
        merged.update(experiment_params(name, node, overrides))
    merged['experiment.name'] = str(name)
    if plant:
        merged[PLANT_KEY] = dict(plant)
        plant_params(merged)                       # an unknown namespace fails here
    return merged
