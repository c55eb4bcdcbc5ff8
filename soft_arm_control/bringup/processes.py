"""The node processes of ``soft-arm-launch``: started at once, logs streamed with a
``[node]`` prefix, stopped SIGINT → SIGTERM → SIGKILL, CPU time sampled from /proc."""
from __future__ import annotations

import os
import signal
import subprocess
import threading
import time

STOP_TIMEOUTS_S = (5.0, 3.0)        # wait after SIGINT, then after SIGTERM, before SIGKILL
CLEAN_EXIT = {0, -signal.SIGINT, 128 + signal.SIGINT}


def _stream(name: str, pipe, out) -> None:
    for line in pipe:
        out.write(f'[{name}] {line}')
        out.flush()


class Stack:
    """The node processes; :meth:`stop` ends them SIGINT → SIGTERM → SIGKILL."""

    def __init__(self, commands: dict[str, list[str]], env: dict, out):
        self.procs: dict[str, subprocess.Popen] = {}
        self.escalated: set[str] = set()
        self.cpu: dict[str, float] = {}
        self._threads = []
        # all at once: the nodes wait for each other over DDS (wait_for_subscribers,
        # wait_for_nodes), so no start order or settling time is needed
        for name, cmd in commands.items():
            self._start(name, cmd, env, out)

    def _start(self, name, cmd, env, out) -> None:
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, bufsize=1,
                                start_new_session=True)   # our Ctrl-C is not theirs
        self.procs[name] = proc
        t = threading.Thread(target=_stream, args=(name, proc.stdout, out),
                             daemon=True)
        t.start()
        self._threads.append(t)

    def sample_cpu(self) -> None:
        """user + sys CPU seconds of each live node from /proc (Linux; kept per node, so a
        node's last value is at most one sample old when it exits)."""
        tick = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100
        for n, p in self.procs.items():
            try:
                with open(f'/proc/{p.pid}/stat', encoding='ascii') as fh:
                    f = fh.read().rsplit(')', 1)[1].split()
                self.cpu[n] = (int(f[11]) + int(f[12])) / tick
            except (OSError, IndexError, ValueError):
                pass

    def exited(self) -> dict[str, int]:
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def stop(self, names=None) -> None:
        names = [n for n in (list(self.procs) if names is None else names)
                 if n in self.procs and self.procs[n].poll() is None]
        for sig, timeout in ((signal.SIGINT, STOP_TIMEOUTS_S[0]),
                             (signal.SIGTERM, STOP_TIMEOUTS_S[1]), (signal.SIGKILL, 10.0)):
            alive = [n for n in names if self.procs[n].poll() is None]
            if not alive:
                break
            if sig != signal.SIGINT:
                self.escalated.update(alive)
            for n in alive:
                self.procs[n].send_signal(sig)
            deadline = time.monotonic() + timeout
            for n in alive:
                try:
                    self.procs[n].wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        for t in self._threads:
            t.join(timeout=1.0)


def children_cpu() -> float:
    """user + sys CPU seconds of the finished child processes of this process."""
    import resource
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime
