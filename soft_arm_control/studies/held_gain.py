"""How much another plant engine answers a held σ, against the PRB model the controller uses.

``python -m soft_arm_control.studies.held_gain NAME [--set KEY=VALUE ...]
[--plant-set KEY=VALUE ...] [--holds 0.001,0.005,0.02,0.1]``

``--set`` changes the arm of both (e.g. ``arm.bodies_per_link=5 arm.link_inertia=6``: the
controller's model of higher order against the rod of the same sub-bodies),
``--plant-set`` the plant only.

From rest at the synergy pose q̄ (``synergy.q_bar``; the straight arm for other families) σ = e_i is held for T; the tip
velocity J(q̄) q̇(T) of each unit σ makes the m×m map G(T) (m/s per σ unit). The law
(22) through the held-period prediction inverts the 1-ms map of the PRB, so it stays
stable only while the plant's map is within a factor ≈ 2 of it (docs/plants.md:
spill-over). Printed per hold T: ‖G_plant‖ / ‖G_prb‖ (spectral norms) and the moduli of
the eigenvalues of G_prb⁻¹ G_plant (the gain error per σ direction).
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from soft_arm_sim.arm.arm_model import ArmModel, plant_params
from soft_arm_sim.arm.synergies import Synergy
from soft_arm_sim.config.experiments import load_experiment
from soft_arm_sim.config.params import ConfigError, parse_overrides
from soft_arm_sim.plant.engines import make_plant, without_engine


def held_map(params: dict, T: float) -> np.ndarray:
    """G(T): the tip velocity after holding each unit σ for T s from rest at q̄ (m × m)."""
    arm = ArmModel(params)
    synergy = Synergy(arm, params)
    q_bar = getattr(synergy, 'q_bar', np.zeros(arm.n))         # the jacobian family's pose
    J = arm.jacobian(q_bar)
    S = synergy.matrix(J)
    cols = []
    for sigma in np.eye(arm.m):
        plant = make_plant(ArmModel(params), params)
        plant.reset(q_bar)
        plant.advance(S @ sigma, T)
        cols.append(J @ plant.v)
    return np.column_stack(cols)


def gain_ratio(params: dict, T: float) -> tuple[float, np.ndarray]:
    """(‖G_plant‖ / ‖G_prb‖, sorted |eig(G_prb⁻¹ G_plant)|) at hold T for the plant of
    ``params`` (``params['plant']`` on top) against the same arm on ``sim.engine: prb``."""
    plant = plant_params(params)
    G = held_map(plant, T)
    G0 = held_map({**without_engine(plant), 'sim.engine': 'prb'}, T)
    eig = np.sort(np.abs(np.linalg.eigvals(np.linalg.solve(G0, G))))
    return float(np.linalg.norm(G, 2) / np.linalg.norm(G0, 2)), eig


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='held_gain', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('name', help='experiment: a config/<name>.yaml or a path')
    ap.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                    help='the model and the plant (e.g. arm.bodies_per_link=5), repeatable')
    ap.add_argument('--plant-set', action='append', default=[], metavar='KEY=VALUE',
                    help='the plant (e.g. sim.engine=elastica), repeatable')
    ap.add_argument('--holds', default='0.001,0.005,0.02,0.1', help='hold times T, s')
    args = ap.parse_args(argv)
    try:
        params = load_experiment(args.name, parse_overrides(args.set) or None,
                                 parse_overrides(args.plant_set))
        holds = [float(t) for t in args.holds.split(',') if t.strip()]
        for T in holds:
            ratio, eig = gain_ratio(params, T)
            print(f'T = {1e3 * T:g} ms: |G| / |G_prb| = {ratio:.3g}, |eig(G_prb^-1 G)| = '
                  + ', '.join(f'{e:.3g}' for e in eig))
    except (ConfigError, ValueError) as exc:
        print(f'held_gain: configuration error: {exc}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
