"""Parallel sweeps: one function over many tasks, here or on a Ray cluster.

Every study of the project (``soft-arm-reach``, ``soft-arm-robustness``) is a list of
independent offline runs. :func:`run_tasks` maps ``fn(shared, task)`` over the tasks and
returns the results in task order, with a progress bar on stderr:

* ``engine=None`` (default): a local pool of ``jobs`` processes (spawn, not fork: a
  forked child of a process with live DDS threads can deadlock); ``jobs = 1`` runs in
  this process.
* ``engine='local'``: a Ray instance started on this machine with ``jobs`` CPUs.
* ``engine=ADDRESS`` (``auto``, ``host:6379`` or ``ray://host:10001``): an existing Ray
  cluster. This checkout's ``soft_arm_sim`` and ``soft_arm_control`` are shipped to it
  (``runtime_env`` ``py_modules``); its nodes need the requirements installed.

``fn`` must be a module-level function (it is pickled to the workers) and ``shared`` the
data every task needs (sent once per worker). Each worker runs with one BLAS thread:
the runs are small matrices and the parallelism is across runs.
"""
from __future__ import annotations

import os
import sys
import time
from typing import Any, Callable, Sequence

ONE_THREAD = {k: '1' for k in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS')}


class Progress:
    """``[done/total] pct  elapsed  ETA`` on one line of ``stream`` (None: silent)."""

    def __init__(self, total: int, stream=sys.stderr, label: str = ''):
        self.total, self.stream, self.label = total, stream, label
        self.done, self.t0 = 0, time.perf_counter()
        self.show()

    def show(self) -> None:
        if self.stream is None:
            return
        el = time.perf_counter() - self.t0
        eta = el / self.done * (self.total - self.done) if self.done else float('nan')
        pct = 100 * self.done // max(self.total, 1)
        bar = '#' * (pct // 5) + '.' * (20 - pct // 5)
        self.stream.write(f'\r{self.label}[{bar}] {self.done:4d}/{self.total} {pct:3d}%  '
                          f'{el:6.1f} s  ETA {eta:6.1f} s ')
        self.stream.flush()

    def step(self) -> None:
        self.done += 1
        self.show()

    def close(self) -> None:
        if self.stream is not None:
            self.stream.write('\n')
            self.stream.flush()


_SHARED: dict = {}


def _init(fn, shared) -> None:
    _SHARED.update(fn=fn, shared=shared)


def _indexed(item):
    i, task = item
    return i, _SHARED['fn'](_SHARED['shared'], task)


def run_tasks(fn: Callable[[Any, Any], Any], tasks: Sequence, shared: Any = None, jobs: int = 2,
              engine: str | None = None, progress=sys.stderr, label: str = '') -> list:
    """[fn(shared, t) for t in tasks], in parallel (see the module doc)."""
    bar = Progress(len(tasks), progress, label)
    try:
        if engine:
            return _ray(fn, tasks, shared, jobs, engine, bar)
        return _local(fn, tasks, shared, jobs, bar)
    finally:
        bar.close()


def _local(fn, tasks, shared, jobs, bar) -> list:
    results: list = [None] * len(tasks)
    if jobs <= 1 or len(tasks) <= 1:
        for i, task in enumerate(tasks):
            results[i] = fn(shared, task)
            bar.step()
        return results
    import multiprocessing as mp
    saved = {k: os.environ.get(k) for k in ONE_THREAD}
    os.environ.update(ONE_THREAD)               # inherited by the spawned workers
    try:
        with mp.get_context('spawn').Pool(min(jobs, len(tasks)), _init, (fn, shared)) as pool:
            for i, res in pool.imap_unordered(_indexed, enumerate(tasks)):
                results[i] = res
                bar.step()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return results


def ray_init(engine: str, jobs: int) -> None:
    """Connect to (``engine`` = address) or start (``'local'``) a Ray instance."""
    import ray
    if ray.is_initialized():
        return
    env: dict = {'env_vars': dict(ONE_THREAD)}
    kwargs: dict = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
    if engine == 'local':
        # Ray starts its workers at nice 15 (its raylet stays responsive); here they share
        # the machine with other work and run at normal priority, as the process pool does
        ray.init(num_cpus=jobs, runtime_env=env, _system_config={'worker_niceness': 0},
                 **kwargs)
    else:
        import soft_arm_control
        import soft_arm_sim
        env['py_modules'] = [soft_arm_sim, soft_arm_control]
        ray.init(address=engine, runtime_env=env, **kwargs)


def _ray_call(fn, shared, task):
    return fn(shared, task)


def _ray(fn, tasks, shared, jobs, engine, bar) -> list:
    import ray
    ray_init(engine, jobs)
    remote = ray.remote(num_cpus=1, max_retries=0)(_ray_call)
    ref_fn, ref_shared = ray.put(fn), ray.put(shared)
    pending = {remote.remote(ref_fn, ref_shared, task): i for i, task in enumerate(tasks)}
    results: list = [None] * len(tasks)
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            results[pending.pop(ref)] = ray.get(ref)
            bar.step()
    return results


def ray_shutdown() -> None:
    """End this process's Ray connection (and a local instance it started)."""
    import ray
    if ray.is_initialized():
        ray.shutdown()
