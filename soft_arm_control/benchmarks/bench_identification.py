"""What the identification costs per state (docs/robustness.md, "2026-12-18, afternoon").

``python -m soft_arm_control.benchmarks.bench_identification NAME [DURATION]`` runs
:func:`~soft_arm_control.studies.experiment.closed_loop` on experiment NAME and prints the
process CPU time of :meth:`Adaptation.observe` (per state), of
:meth:`MomentumRows.node` (per call: the regressor calls of a window boundary) and of the
law's :meth:`SynergyController.command`, measured around each call (no profiler). Run it
back to back against another checkout (``PYTHONPATH``) on the same machine; set
``OPENBLAS_NUM_THREADS=1`` for the nodes' setting.
"""
from __future__ import annotations

import sys
import time

from soft_arm_control.core import adaptation, controller, momentum
from soft_arm_control.studies import experiment
from soft_arm_sim.blas import one_blas_thread_or_say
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


def main(argv=None) -> int:
    one_blas_thread_or_say()                 # small matrices: one BLAS thread
    argv = sys.argv[1:] if argv is None else argv
    name, duration = argv[0], float(argv[1]) if len(argv) > 1 else 10.0
    acc = {'observe': [0.0, 0], 'node': [0.0, 0], 'command': [0.0, 0]}
    timed(adaptation.Adaptation, 'observe', acc['observe'])
    timed(momentum.MomentumRows, 'node', acc['node'])
    timed(controller.SynergyController, 'command', acc['command'])
    t0 = time.process_time()
    log, _ = experiment.closed_loop(load_experiment(name), duration)
    n = len(log.t)
    print(f'{name} {duration:g} s, {n} states, process CPU {time.process_time() - t0:.1f} s: '
          + ', '.join(f'{k} {1e6 * s / n:.1f} us/state ({1e6 * s / max(c, 1):.0f} us/call, '
                      f'{c} calls)' for k, (s, c) in acc.items()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
