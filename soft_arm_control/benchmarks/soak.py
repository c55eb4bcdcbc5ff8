"""``soft-arm-soak`` / ``make soak``: a long real-time run of the stack, measured.

Runs ``soft-arm-launch planar_circle`` for ``--duration`` s (default 600) in real time,
recorded, and prints: the resident memory (RSS) of every node process sampled every
``--sample-s`` (first, after the first minute, last, max: a leak shows as growth after
the first minute), what the bag lost (the recorder's count from the stamps, and the
analysis's), the simulator's counters (its last /diagnostics in the bag), and the wall
time and peak RSS of ``soft-arm-analyze`` on the bag, run in its own process. Asserts
nothing; figures on a shared machine are noisy.

``--analysis-only`` skips the stack: a bag of ``--duration`` s is written from an offline
run (10 s of the planar circle, repeated; no ``tip``, a target every 10 ms, as the stack
records) and only the
analysis is measured.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from soft_arm_control.bringup.bringup import launch
from soft_arm_control.bringup.description import NODES
from soft_arm_sim.config.experiments import load_experiment

ANALYSIS = ('import resource, sys, time\n'
            'from soft_arm_control.analysis.report import main\n'
            't = time.perf_counter()\n'
            'rc = main(sys.argv[1:])\n'
            'print("SOAK_ANALYSIS", rc, time.perf_counter() - t,'
            ' resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)\n')


def node_pids() -> dict[str, int]:
    """{node: pid} of the node processes started by this process (``python -m MODULE``)."""
    me, out = os.getpid(), {}
    modules = {mod: name for name, (_, mod) in NODES.items()}
    for pid in filter(str.isdigit, os.listdir('/proc')):
        try:
            stat = Path(f'/proc/{pid}/stat').read_text()
            ppid = int(stat.rsplit(')', 1)[1].split()[1])
            cmd = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
        except (OSError, IndexError, ValueError):
            continue
        if ppid != me:
            continue
        for arg in cmd:
            name = modules.get(arg.decode(errors='replace'))
            if name:
                out[name] = int(pid)
    return out


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


class RssSampler(threading.Thread):
    """Samples the RSS of every node every ``period_s`` while the stack runs."""

    def __init__(self, period_s: float):
        super().__init__(daemon=True)
        self.period_s, self.samples = period_s, {}     # node -> [(t, MB)]
        self.stop = threading.Event()
        self.t0 = time.monotonic()

    def run(self) -> None:
        while not self.stop.wait(self.period_s):
            t = time.monotonic() - self.t0
            for name, pid in node_pids().items():
                mb = rss_mb(pid)
                if mb is not None:
                    self.samples.setdefault(name, []).append((t, mb))

    def summary(self, after_s: float) -> dict:
        out = {}
        for name, s in self.samples.items():
            late = [mb for t, mb in s if t >= after_s] or [s[-1][1]]
            out[name] = {'first_mb': s[0][1], 'after_first_minute_mb': late[0],
                         'last_mb': s[-1][1], 'max_mb': max(mb for _, mb in s),
                         'growth_after_first_minute_mb': s[-1][1] - late[0],
                         'samples': len(s)}
        return out


def analyse(bag: Path, out: Path) -> dict:
    """soft-arm-analyze on ``bag`` in its own process: exit code, wall s, peak RSS MB."""
    proc = subprocess.run([sys.executable, '-c', ANALYSIS, str(bag), '--out', str(out)],
                          capture_output=True, text=True)
    for line in proc.stdout.splitlines():
        if line.startswith('SOAK_ANALYSIS'):
            _, rc, wall, peak = line.split()
            return {'exit': int(rc), 'wall_s': float(wall), 'peak_rss_mb': float(peak)}
    return {'exit': proc.returncode, 'error': (proc.stderr or proc.stdout)[-2000:]}


def synthetic_bag(path: Path, duration: float) -> Path:
    """A bag of ``duration`` s at 1 kHz: a 10-s offline planar circle repeated (stamps
    continued), written as the stack records it (:func:`~.runlog_bag.runlog_to_bag`)."""
    import numpy as np
    from soft_arm_control.analysis.runlog_bag import runlog_to_bag
    from soft_arm_control.core.runlog import RunLog
    from soft_arm_control.studies import experiment
    part = experiment.run(load_experiment('planar_circle'), 10.0)
    reps = max(1, int(round(duration / 10.0)))
    arrays = {k: np.concatenate([getattr(part, k)] * reps) for k in
              ('q', 'v', 'x', 'xd', 'vd', 'sigma', 'tau', 'cond', 'clamped')}
    t = np.arange(len(arrays['q'])) * (part.t[1] - part.t[0])
    log = RunLog(t=t, params=part.params, **arrays)
    return runlog_to_bag(log, path, segment_s=10.0, tip=False, target_every=10)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='soft-arm-soak', description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=600.0, help='s of real time')
    ap.add_argument('--experiment', default='planar_circle')
    ap.add_argument('--sample-s', type=float, default=5.0, help='RSS sampling period, s')
    ap.add_argument('--bag-dir', default=None, help='default: a temp folder')
    ap.add_argument('--json', type=Path, help='also write the figures here')
    ap.add_argument('--analysis-only', action='store_true',
                    help='no stack: the analysis of a synthetic bag of --duration s')
    a = ap.parse_args(argv)
    bag_dir = a.bag_dir or tempfile.mkdtemp(prefix='soft_arm_soak_')
    if a.analysis_only:
        t0 = time.perf_counter()
        bag = synthetic_bag(Path(bag_dir) / 'synthetic', a.duration)
        size = sum(f.stat().st_size for f in bag.iterdir()) / 2**20
        print(f'synthetic bag of {a.duration:g} s: {bag} ({size:.0f} MiB, written in '
              f'{time.perf_counter() - t0:.0f} s)')
        print(json.dumps(analyse(bag, Path(bag_dir) / 'analysis'), indent=2))
        return 0
    run = time.strftime('soak_%Y%m%d_%H%M%S')
    sampler = RssSampler(a.sample_s)
    sampler.start()
    res = launch(a.experiment, a.duration, bag_dir=bag_dir, run_name=run, analyze=False,
                 out=open(os.devnull, 'w'))
    sampler.stop.set()
    sampler.join()
    fig: dict = {'command': ' '.join(['soft-arm-soak'] + list(argv or sys.argv[1:])),
                 'launch_exit': res.code, 'wall_s': res.wall_s, 'bag': str(res.bag),
                 'rss': sampler.summary(after_s=60.0)}
    if res.bag is not None and (res.bag / 'metadata.yaml').exists():
        from soft_arm_sim.io.provenance import read_recorder_status
        rec = read_recorder_status(res.bag)
        fig['recorder'] = {k: rec.get(k) for k in ('messages_written', 'lost', 'write_failed',
                                                    'messages_dropped_after_failure')}
        out = Path(bag_dir) / f'{run}_analysis'
        fig['analysis'] = analyse(res.bag, out)
        met = json.loads((out / 'metrics.json').read_text()) if (out / 'metrics.json').exists() \
            else {}
        loop = met.get('loop') or {}
        fig['analysis_lost'] = loop.get('lost')
        fig['analysis_skipped'] = loop.get('skipped')
        fig['simulator'] = (loop.get('diagnostics') or {}).get('simulator')
        fig['rms_error_m'] = met.get('rms_error_m')
    print(json.dumps(fig, indent=2, default=str))
    if a.json:
        a.json.write_text(json.dumps(fig, indent=2, default=str) + '\n')
    return res.code


if __name__ == '__main__':
    sys.exit(main())
