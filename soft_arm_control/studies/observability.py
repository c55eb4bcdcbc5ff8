"""What a sensor suite observes of the arm, and how fast the estimator converges.

``python -m soft_arm_control.studies.observability [EXPERIMENT] [--set sensing.KEY=VALUE]``
linearises eq. (1) at a bent pose (the arm at rest under a τ that bends it like the circle
does), with the estimator's own F (one control period), Q and the suite's H and R
(:mod:`soft_arm_control.core.observation`), and prints per mode of F (λ = log(μ)/Δ for its
eigenvalue μ: the slow bending modes are lightly damped pairs, the fast ones real and
heavily damped), the slowest first:

* ``obs`` — the PBH measure |H v| / |v| of the mode's eigenvector v (0: unobservable);
* ``std`` — the steady prior standard deviation of its modal coordinate (the filter's
  Riccati solution, DARE) against its open-loop std under the same Q (a mode the suite
  does not see keeps its open-loop std: the model alone carries it);
* the slowest closed-loop error rates of the steady filter, eig((I − G H) F): how fast an
  initial error dies out (the time constants, s).
"""
from __future__ import annotations

import argparse

import numpy as np
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

from soft_arm_sim.blas import one_blas_thread_or_say
from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.experiments import load_experiment
from soft_arm_sim.config.params import parse_overrides, resolve
from soft_arm_sim.plant.sensing import SENSING_PARAMS
from soft_arm_sim.plant.sparse_sensing import Reading

from soft_arm_control.core.estimator import StateEstimator


def bent_pose(arm) -> tuple[np.ndarray, np.ndarray]:
    """(q rad, τ N·m): the pose K q = 0.2 K₀ cos(0…3 rad along the arm), held by
    τ = K q + G(q) (at rest)."""
    q = np.linalg.solve(arm.K, 0.2 * arm.K[0, 0] * np.cos(np.linspace(0.0, 3.0, arm.n)))
    return q, arm.K @ q + arm.gravity(q)


def linear_model(params, sensing):
    """(μ, V: eigen of F; F, Q, H, R, the estimator) at the bent pose for ``sensing``."""
    est = StateEstimator(ArmModel(params), params, sensing)
    n, s = est.n, resolve(SENSING_PARAMS, sensing)
    q, tau = bent_pose(est.arm)
    x = np.r_[q, np.zeros(n)]
    F = est._transition(x, tau)
    if s['sensing.suite'] == 'joints':
        readings = [Reading('joints', 0, 0, q, None if s['sensing.velocity'] == 'none' else x[n:])]
    else:
        readings = [Reading('tip', 0, 0, np.zeros(est.arm.m))] + [
            Reading('imu', 0, 0, np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), link)
            for link in est.obs.links]
    _, H, r, _ = est.obs.stack(readings, x)
    if H.ndim == 1:
        H = np.eye(2 * n)[H]
    mu, V = np.linalg.eig(F)
    return mu, V, F, est.Q, H, np.diag(r), est


def report(name: str, sensing: dict, modes: int = 8) -> None:
    params = load_experiment(name)
    mu, V, F, Q, H, R, est = linear_model(params, sensing)
    P = solve_discrete_are(F.T, H.T, Q, R)                  # prior covariance, steady
    G = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    P_open = solve_discrete_lyapunov(F, Q)
    lam = np.log(np.maximum(np.abs(mu), 1e-300)) / est.h + 1j * np.angle(mu) / est.h
    Vi = np.linalg.inv(V)
    order = np.argsort(np.abs(lam))
    print(f'## {name} {sensing}')
    print('| mode | λ (1/s) | f (Hz) | obs | std (filter) | std (open loop) |')
    print('|---|---|---|---|---|---|')
    seen = set()
    for i in order:
        if len(seen) >= modes or (lam[i].real, abs(lam[i].imag)) in seen:
            continue
        seen.add((lam[i].real, abs(lam[i].imag)))
        v = V[:, i]
        obs = np.linalg.norm(H @ v) / np.linalg.norm(v)
        s_f = np.sqrt(abs(Vi[i] @ P @ Vi[i].conj()))
        s_o = np.sqrt(abs(Vi[i] @ P_open @ Vi[i].conj()))
        print(f'| {len(seen)} | {lam[i].real:.3g} ± {abs(lam[i].imag):.3g}i | '
              f'{abs(lam[i].imag) / (2 * np.pi):.3g} | {obs:.2e} | {s_f:.2e} | {s_o:.2e} |')
    rates = np.log(np.abs(np.linalg.eigvals((np.eye(len(F)) - G @ H) @ F))) / est.h
    slow = np.sort(-rates)[:3]
    print(f'\nslowest error time constants of the steady filter: '
          f'{", ".join(f"{1 / r:.3g} s" for r in slow)}; steady std q '
          f'{np.sqrt(np.mean(np.diag(P)[:est.n])):.2e} rad, q̇ '
          f'{np.sqrt(np.mean(np.diag(P)[est.n:])):.2e} rad/s\n')


def main(argv=None) -> int:
    one_blas_thread_or_say()                 # small matrices: one BLAS thread
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('experiment', nargs='?', default='planar_circle')
    ap.add_argument('--set', action='append', default=[], metavar='sensing.KEY=VALUE')
    ap.add_argument('--modes', type=int, default=8)
    args = ap.parse_args(argv)
    report(args.experiment, parse_overrides(args.set) or {'sensing.suite': 'tip_imu'},
           args.modes)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
