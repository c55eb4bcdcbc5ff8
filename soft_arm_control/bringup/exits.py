"""What a node's exit status means for the run: one rule for ``ros2 launch``
(``launch/soft_arm.launch.py``) and ``soft-arm-launch`` (:mod:`.bringup`).

Pure (no ``launch`` import): the launch file calls :func:`node_exit` from each node's
``on_exit`` and raises on a failure, which makes ``LaunchService.run()`` (and so
``ros2 launch``) return 1 — launch catches an exception of an event handler, logs
``Caught exception in launch (see debug for traceback): <message>``, shuts the launch down
and returns 1 (``launch/launch_service.py``, ``run_async``, jazzy branch).
"""
from __future__ import annotations

import signal
from typing import NamedTuple

RUN_OWNER = 'simulator'               # the run ends when this node exits
MEANING = {2: 'configuration error', 3: 'the plant diverged'}   # the nodes' own exit codes


class NodeExit(NamedTuple):
    """What to do when a node exits: ``failed`` (end the launch with an error), ``shutdown``
    (end the launch cleanly), and the one-line ``message`` (empty for a node that ends
    cleanly without ending the run)."""
    failed: bool
    shutdown: bool
    message: str


def exit_meaning(code: int) -> str:
    """``exit 3: the plant diverged``, ``exit 1``, ``killed by SIGKILL`` (a negative code: the
    signal, as subprocess and launch report it), ``exit 0``."""
    if code < 0:
        try:
            return f'killed by {signal.Signals(-code).name}'
        except ValueError:
            return f'killed by signal {-code}'
    return f'exit {code}' + (f': {MEANING[code]}' if code in MEANING else '')


def node_exit(name: str, code: int | None) -> NodeExit:
    """The launch's decision when node ``name`` exits with ``code`` (None: unknown, a
    failure): any non-zero code fails the launch (the simulator's divergence 3, a
    configuration error 2, a crash, a signal); the simulator's 0 ends it cleanly; another
    node's 0 changes nothing (it is stopping because the launch is)."""
    if code is None or code != 0:
        what = exit_meaning(code) if code is not None else 'exit status unknown'
        return NodeExit(True, True, f'{name} failed ({what})')
    if name == RUN_OWNER:
        return NodeExit(False, True, f'{name} finished')
    return NodeExit(False, False, '')
