"""One BLAS thread per process (no rclpy): the nodes, the offline tools and the tests."""
from __future__ import annotations

import os
import sys


#: The variables that set the BLAS thread count when the user sets them.
BLAS_VARIABLES = ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS')


def one_blas_thread(environ=os.environ) -> str | None:
    """One BLAS thread in this process, unless the environment sets a count itself: the
    matrices are small (n ≤ 40, the filter's 2n) and a multi-threaded BLAS spins its
    workers — in a node at its SCHED_FIFO priority against the other real-time nodes
    (docs/realtime.md); offline, on a machine with other work, a 2n × 2n product then costs
    up to 20× more (the estimator's tests: 57 s against 2.7 s). The launchers also set the
    variables (``BLAS_ENV``); this covers a node started by hand (``ros2 run``), the
    offline tools and the tests, whose numpy is loaded already. Returns None, or why no
    limit was applied when one was due (threadpoolctl missing: the caller warns)."""
    if any(k in environ for k in BLAS_VARIABLES):
        return None
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return ('threadpoolctl is not installed: BLAS threads not limited (pip install '
                'threadpoolctl, or export OPENBLAS_NUM_THREADS=1)')
    threadpool_limits(limits=1, user_api='blas')
    return None


def one_blas_thread_or_say() -> None:
    """:func:`one_blas_thread` for a command-line tool: why not, on stderr."""
    why = one_blas_thread()
    if why:
        print(why, file=sys.stderr)
