"""What the identification costs per state (docs/robustness.md, "2026-12-18, afternoon").

``python -m soft_arm_control.benchmarks.bench_identification NAME [DURATION] [--replay]``

* default: runs :func:`~soft_arm_control.studies.experiment.closed_loop` on experiment NAME
  and prints the process CPU time of :meth:`Adaptation.observe` (per state), of
  :meth:`MomentumRows.node` (per call) and of the law's :meth:`SynergyController.command`,
  measured around each call (no profiler);
* ``--replay``: the states of a paper's-law run on a plant with K +20 % fed to a fresh
  :class:`Adaptation` (no controller, no plant in between): the percentiles of
  ``observe``'s time per state — where the nodes' and the refits' work falls.

Run it back to back against another checkout (``PYTHONPATH``) on the same machine; set
``OPENBLAS_NUM_THREADS=1`` for the nodes' setting.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from soft_arm_control.core import adaptation, controller, momentum
from soft_arm_control.studies import experiment
from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.experiments import load_experiment


def timed(cls, name: str, acc: list) -> None:
    """Wrap ``cls.name`` to add its process CPU time (s) and call count to ``acc``."""
    f = getattr(cls, name)

    def g(*a, **k):
        t0 = time.process_time()
        out = f(*a, **k)
        acc[0] += time.process_time() - t0
        acc[1] += 1
        return out
    setattr(cls, name, g)


def closed_loop(name: str, duration: float) -> str:
    acc = {k: [0.0, 0] for k in ('observe', 'node', 'command')}
    timed(adaptation.Adaptation, 'observe', acc['observe'])
    timed(momentum.MomentumRows, 'node', acc['node'])
    timed(controller.SynergyController, 'command', acc['command'])
    t0 = time.process_time()
    log, _ = experiment.closed_loop(load_experiment(name), duration)
    n = len(log.t)
    return (f'{name} {duration:g} s, {n} states, process CPU {time.process_time() - t0:.1f} s: '
            + ', '.join(f'{k} {1e6 * s / n:.1f} us/state ({1e6 * s / max(c, 1):.0f} us/call, '
                        f'{c} calls)' for k, (s, c) in acc.items()))


def replay(name: str, duration: float) -> str:
    stiff = np.atleast_1d(load_experiment(name)['arm.stiffness']).astype(float)
    p = load_experiment(name, None, {'arm.stiffness': (1.2 * stiff).tolist()})
    log = experiment.run({**p, 'adaptation.enabled': False, 'supervisor.enabled': False},
                         duration)
    law, ts = adaptation.Adaptation(ArmModel(p), p), []
    for i in range(len(log.t)):
        t0 = time.process_time()
        law.observe(log.t[i], log.q[i], log.v[i], log.sigma[i])
        ts.append(time.process_time() - t0)
    us = 1e6 * np.array(ts)
    return (f'{name} {duration:g} s replayed: observe mean {us.mean():.0f} us, percentiles '
            '50/80/90/95/99/max ' + ' / '.join(f'{np.percentile(us, q):.0f}'
                                               for q in (50, 80, 90, 95, 99, 100)) + ' us')


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = [a for a in argv if a != '--replay']
    name, duration = args[0], float(args[1]) if len(args) > 1 else 10.0
    print((replay if '--replay' in argv else closed_loop)(name, duration))
    return 0


if __name__ == '__main__':
    sys.exit(main())
