"""One stop path: Ctrl-C (once or twice) and SIGTERM end every node quietly, exit 0."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from soft_arm_sim.config.params import find_config

FILES = ['--params-file', str(find_config('arm_planar')),
         '--params-file', str(find_config('planar_circle'))]
NODES = {   # module, extra arguments, a log line that says the node is up
    'simulator': ('soft_arm_sim.ros.simulator_node', [], 'real time'),
    'controller': ('soft_arm_control.ros.controller_node', [], 'sync_target'),
    'trajectory': ('soft_arm_control.ros.trajectory_node', [], 'trajectory'),
    'recorder': ('soft_arm_sim.recording.recorder_node', ['-p', 'bag_dir:={tmp}'], 'recording'),
}
SIGNALS = {'sigint': [signal.SIGINT], 'sigint_twice': [signal.SIGINT, signal.SIGINT],
           'sigterm': [signal.SIGTERM]}


def run_and_stop(node: str, signals, tmp) -> tuple[int, str]:
    module, extra, ready = NODES[node]
    args = [a.format(tmp=tmp) for a in extra]
    proc = subprocess.Popen([sys.executable, '-m', module, '--ros-args', *FILES, *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines, up = [], threading.Event()

    def read():
        for line in proc.stdout:
            lines.append(line)
            if ready in line:
                up.set()
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert up.wait(60.0), ''.join(lines)
        time.sleep(0.3)                      # let it run a little (timers, the loop thread)
        for sig in signals:
            proc.send_signal(sig)
            time.sleep(0.05)
        code = proc.wait(30.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(5.0)
    return code, ''.join(lines)


@pytest.mark.parametrize('how', sorted(SIGNALS))
@pytest.mark.parametrize('node', sorted(NODES))
def test_node_stops_quietly(node, how, tmp_path, ros_domain):
    code, out = run_and_stop(node, SIGNALS[how], tmp_path)
    assert code == 0, out
    for bad in ('Traceback', 'FATAL', 'RCLError', 'KeyboardInterrupt', 'Aborted'):
        assert bad not in out, out


if __name__ == '__main__':          # the 30-of-30 check: python test/test_stop.py [N]
    import tempfile
    n, fails = int(sys.argv[1]) if len(sys.argv) > 1 else 30, 0
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    for node in NODES:
        for how, sigs in SIGNALS.items():
            for _ in range(n):
                code, out = run_and_stop(node, sigs, tempfile.mkdtemp())
                bad = code != 0 or any(b in out for b in ('Traceback', 'FATAL', 'RCLError'))
                fails += bad
            print(f'{node} {how}: {n - fails} of {n} quiet', flush=True)
            fails = 0
