"""``soft-arm-benchmark``: the core's speed and the paper's numbers, printed as tables.

Speed (``--speed``, default): median time of one controller tick (σ from a state) and of one
plant step for n = 20 (planar) and n = 40 (spatial), each beside its *floor* — the summed
median time of the bare Pinocchio calls that step needs, measured in the same run — and
the wall time of the 60-s planar circle offline at 1 kHz.

Exactness (``--steady``): the steady tip error where the target is reachable (median, p95,
max over the steady window of :mod:`soft_arm_control.core.metrics`) and the convergence
time of the offline planar circle (60 s), ``spatial_circle_fast`` (60 s) and
``spatial_circle`` with the paper's gains (150 s: its ideal (26) reaches 10 µm only after
≈ 100 s), against the targets of "exact end to end".

Tables (``--tables``): the planar circle (27) for every synergy family and the fully
actuated baseline; the spatial circle (29) for both joint orders with the paper's gains
and with ``spatial_circle_fast``. Figures are medians over ``--repeat`` timings; numbers
depend on the machine's load, ratios measured in the same run less so.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.integrate import solve_ivp

from soft_arm_sim.blas import one_blas_thread_or_say
from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.plant.integrator import Plant

from soft_arm_control.core.controller import SynergyController
from soft_arm_control.studies.experiment import run
from soft_arm_sim.config.experiments import load_experiment


def median_us(fn, repeat: int) -> float:
    """Median wall time of ``fn()`` over ``repeat`` calls, µs (after 20 warm-up calls)."""
    for _ in range(20):
        fn()
    ts = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts[i] = time.perf_counter() - t0
    return float(np.median(ts) * 1e6)


def speed_rows(experiment: str, repeat: int) -> list[dict]:
    params = load_experiment(experiment)
    arm = ArmModel(params)
    ctrl = SynergyController(arm, params)
    plant = Plant(ArmModel(params), params)
    rng = np.random.default_rng(0)
    q, v = rng.uniform(-0.1, 0.1, arm.n), rng.uniform(-0.5, 0.5, arm.n)
    xd = arm.tip(q) - 0.05
    model, data, frame, zero = arm.model, arm.data, arm.tip_frame, np.zeros(arm.n)
    tau = np.zeros(arm.n)

    def tick():
        ctrl.command(q, v, xd)

    stage_aba = ctrl.held is not None and ctrl.held.corrects and ctrl.held.steps == 1

    def tick_floor_calls():
        pin.forwardKinematics(model, data, q, v, zero)
        pin.updateFramePlacement(model, data, frame)
        pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED)
        pin.nonLinearEffects(model, data, q, v)
        pin.crba(model, data, q)
        if stage_aba:                              # the held period's ROS2 second stage
            pin.aba(model, data, q, v, tau)

    def step():
        plant.q, plant.v = q.copy(), v.copy()
        plant.step(tau)

    pm, pd = plant.arm.model, plant.arm.data

    def step_floor_calls():
        pin.crba(pm, pd, q)
        pin.nonLinearEffects(pm, pd, q, v)
        if plant.method == 'ros2':
            pin.aba(pm, pd, q, v, tau)

    target = 60.0 if arm.n <= 20 else 120.0
    return [
        {'what': f'controller tick, n = {arm.n}', 'median_us': median_us(tick, repeat),
         'floor_us': median_us(tick_floor_calls, repeat), 'target_us': target},
        {'what': f'plant step ({plant.method}), n = {arm.n}', 'median_us': median_us(step, repeat),
         'floor_us': median_us(step_floor_calls, repeat), 'target_us': target},
    ]


def print_speed(repeat: int) -> list[dict]:
    rows = speed_rows('planar_circle', repeat) + speed_rows('spatial_circle', repeat)
    print(f'{"step":34s} {"median µs":>10s} {"floor µs":>9s} {"×floor":>7s} {"target µs":>10s}')
    for r in rows:
        print(f'{r["what"]:34s} {r["median_us"]:10.1f} {r["floor_us"]:9.1f} '
              f'{r["median_us"] / r["floor_us"]:7.2f} {r["target_us"]:10.0f}')
    t0, c0 = time.perf_counter(), time.process_time()
    log = run(load_experiment('planar_circle'), 60.0)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    met = log.metrics()
    rows.append({'what': 'planar circle 60 s offline at 1 kHz', 'wall_s': wall, 'cpu_s': cpu,
                 'target_s': 8.0, 'rms_error_m': met['rms_error_m'],
                 'steady_error_median_m': met['steady_error_median_m']})
    steady = met['steady_error_median_m']
    print(f'planar circle, 60 s at 1 kHz offline: {wall:.2f} s wall, {cpu:.2f} s CPU '
          f'(target ≤ 8 s), RMS {rows[-1]["rms_error_m"]:.4f} m, steady median '
          + ('—' if steady is None else f'{1e3 * steady:.4f} mm'))
    return rows


def radau_reference(arm: ArmModel, q0: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """(q, q̇) after T s of passive motion (τ = 0) from rest at q0, scipy Radau, rtol 1e-10."""
    n = arm.n

    def f(_, y):
        return np.concatenate([y[n:], arm.forward_dynamics(y[:n], y[n:], np.zeros(n))])
    sol = solve_ivp(f, (0, T), np.concatenate([q0, np.zeros(n)]), method='Radau',
                    rtol=1e-10, atol=1e-12)
    return sol.y[:n, -1], sol.y[n:, -1]


def passive(params: dict, h: float, q0: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """(q, q̇) after T s of passive motion from rest at q0 with the plant at step h."""
    plant = Plant(ArmModel(params), {**params, 'sim.step_s': h})
    plant.reset(q0)
    plant.advance(np.zeros(plant.arm.n), T)
    return plant.q, plant.v


def energy_drift(params: dict, h: float, q0: np.ndarray, T: float) -> float:
    """Relative energy change after T s, no damping, no gravity, no input (≤ 0: dissipated)."""
    params = {**params, 'arm.damping': [0.0], 'arm.gravity': [0.0, 0.0, 0.0], 'sim.step_s': h}
    arm = ArmModel(params)
    plant = Plant(arm, params)
    plant.reset(q0)
    E0 = sum(arm.energy(plant.q, plant.v))
    plant.advance(np.zeros(arm.n), T)
    return (sum(arm.energy(plant.q, plant.v)) - E0) / E0


def print_accuracy(T: float = 0.4, bend: float = 0.05) -> list[dict]:
    """Error vs step size against Radau and the observed order, per arm and method."""
    rows = []
    print(f'\nplant accuracy: {T} s passive from a {bend} rad/joint bend vs Radau (rtol 1e-10)')
    print(f'{"arm":8s} {"method":6s} ' + ' '.join(f'{"h=" + str(h):>10s}' for h in STEPS)
          + f' {"order":>6s} {"energy drift 1 s, h=1 ms":>25s}')
    for kind in ('planar', 'spatial'):
        base = load_experiment(f'{kind}_circle')
        arm = ArmModel(base)
        q0 = np.full(arm.n, bend)
        q_ref, _ = radau_reference(arm, q0, T)
        for method in ('ros2', 'euler'):
            params = {**base, 'sim.integrator': method}
            errs = [float(np.abs(passive(params, h, q0, T)[0] - q_ref).max()) for h in STEPS]
            order = float(np.mean(np.log2(np.array(errs[:-1]) / np.array(errs[1:]))))
            drift = energy_drift(params, 1e-3, q0, 1.0)
            rows.append({'arm': kind, 'method': method, 'steps_s': STEPS, 'max_abs_q_error_rad': errs,
                         'observed_order': order, 'energy_drift_1s': drift})
            print(f'{kind:8s} {method:6s} ' + ' '.join(f'{e:10.2e}' for e in errs)
                  + f' {order:6.2f} {drift:25.2e}')
    return rows


STEPS = (2e-3, 1e-3, 5e-4)

# (experiment, duration s, steady median target m, steady max target m); None: no target
STEADY_CASES = (('planar_circle', 60.0, 1e-4, None), ('spatial_circle_fast', 60.0, 3e-4, 1e-3),
                ('spatial_circle', 150.0, None, None))


def print_steady() -> list[dict]:
    """The steady error where reachable and the convergence time of the offline runs."""
    print('\noffline steady error where reachable (median / p95 / max over the steady window)')
    print(f'{"experiment":22s} {"run s":>6s} {"from s":>7s} {"median mm":>10s} {"p95 mm":>8s} '
          f'{"max mm":>8s} {"t<1cm s":>8s}  target')
    rows = []
    for name, duration, med_target, max_target in STEADY_CASES:
        m = run(load_experiment(name), duration).metrics()
        row = {'experiment': name, 'duration_s': duration, 'median_target_m': med_target,
               'max_target_m': max_target,
               **{k: m[k] for k in ('steady_start_s', 'steady_error_median_m',
                                    'steady_error_p95_m', 'steady_error_max_m',
                                    'convergence_time_s', 'diverged')}}
        rows.append(row)

        def mm(v):
            return '—' if v is None else f'{1e3 * v:.4f}'
        target = ' '.join(f'{k} ≤ {1e3 * v:g} mm' for k, v in (('median', med_target),
                                                               ('max', max_target)) if v)
        start, conv = row['steady_start_s'], row['convergence_time_s']
        print(f'{name:22s} {duration:6.0f} {"—" if start is None else f"{start:.1f}":>7s} '
              f'{mm(row["steady_error_median_m"]):>10s} {mm(row["steady_error_p95_m"]):>8s} '
              f'{mm(row["steady_error_max_m"]):>8s} {"—" if conv is None else f"{conv:.2f}":>8s}'
              f'  {target or "(paper gains, reported)"}', flush=True)
    return rows

TABLE_COLUMNS = ('rms_error_m', 'ideal_rms_error_m', 'convergence_time_s',
                 'steady_error_median_m', 'steady_error_max_m', 'out_of_reach_fraction',
                 'max_abs_sigma', 'diverged')


def experiment_rows(duration: float | None) -> list[dict]:
    cases = [('planar_circle', f'planar, {fam}', {'synergy.family': fam})
             for fam in ('jacobian', 'ramp', 'cosine', 'identity')]
    cases += [(name, f'spatial {order}, {name}', {'arm.joint_order': order})
              for name in ('spatial_circle', 'spatial_circle_fast')
              for order in ('pitch_first', 'yaw_first')]
    rows = []
    for name, label, overrides in cases:
        t0 = time.perf_counter()
        m = run(load_experiment(name, overrides), duration).metrics()
        m.update(case=label, wall_time_s=time.perf_counter() - t0)
        rows.append(m)
        print(format_row(m), flush=True)
    return rows


def format_row(m: dict) -> str:
    def f(v):
        return '—' if v is None else (f'{v:.4f}' if isinstance(v, float) else str(v))
    return '| ' + ' | '.join([m['case']] + [f(m.get(c)) for c in TABLE_COLUMNS]
                             + [f'{m["wall_time_s"]:.1f}']) + ' |'


def main(argv=None) -> int:
    one_blas_thread_or_say()                 # small matrices: one BLAS thread
    ap = argparse.ArgumentParser(prog='soft-arm-benchmark', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--tables', action='store_true', help='also run the experiment tables')
    ap.add_argument('--steady', action='store_true',
                    help='also print the steady error of the offline circles (≈ 4 min)')
    ap.add_argument('--no-speed', action='store_true', help='skip the speed figures')
    ap.add_argument('--accuracy', action='store_true',
                    help='also print the plant integrators\' error vs step size and energy drift')
    ap.add_argument('--repeat', type=int, default=2000, help='timings per figure')
    ap.add_argument('--duration', type=float, help='experiment length for the tables, s')
    ap.add_argument('--json', type=Path, help='write every figure to this JSON file')
    args = ap.parse_args(argv)
    out: dict = {}
    if not args.no_speed:
        out['speed'] = print_speed(args.repeat)
    if args.steady:
        out['steady'] = print_steady()
    if args.accuracy:
        out['accuracy'] = print_accuracy()
    if args.tables:
        print('\n| case | ' + ' | '.join(TABLE_COLUMNS) + ' | wall s |')
        print('|' + '---|' * (len(TABLE_COLUMNS) + 2))
        out['experiments'] = experiment_rows(args.duration)
    if args.json:
        args.json.write_text(json.dumps(out, indent=2, default=str) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
