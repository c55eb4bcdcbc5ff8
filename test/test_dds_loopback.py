"""DDS stays on loopback: every UDP socket of the stack's node processes is bound to
127.0.0.1 (or a multicast group), read from /proc/<pid>/fd and /proc/<pid>/net/udp{,6}
(docs/reliability.md, "DDS stays on this host")."""
import ipaddress
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from soft_arm_control.bringup.description import DDS_PROFILE, DDS_PROFILE_ENV, DDS_RANGE_ENV, \
    NODES, dds_env

# ROS stacks run one at a time (make test: --dist loadgroup): two real-time stacks at
# once on two cores answer ~10 % of their states in time (docs/realtime.md, Test time)
pytestmark = pytest.mark.xdist_group('stack')

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config'
LOOPBACK = ipaddress.ip_address('127.0.0.1')


def local_address(field: str) -> tuple[str, int]:
    """``ADDRESS:PORT`` of /proc/net/udp{,6} (hex; the kernel prints each 32-bit word of
    the address in host byte order) as (address, port)."""
    addr, port = field.split(':')
    raw = b''.join(struct.pack('=I', int(addr[i:i + 8], 16)) for i in range(0, len(addr), 8))
    return str(ipaddress.ip_address(raw)), int(port, 16)


def udp_sockets(pid: int) -> set[tuple[str, int]]:
    """The (address, port) every UDP socket of process ``pid`` is bound to."""
    inodes = set()
    for fd in Path(f'/proc/{pid}/fd').iterdir():
        try:
            link = os.readlink(fd)
        except FileNotFoundError:          # closed meanwhile
            continue
        if link.startswith('socket:['):
            inodes.add(link[8:-1])
    bound = set()
    for table in ('udp', 'udp6'):
        for line in Path(f'/proc/{pid}/net/{table}').read_text().splitlines()[1:]:
            fields = line.split()
            if fields[9] in inodes:
                bound.add(local_address(fields[1]))
    return bound


def exposed(bound) -> list[tuple[str, int]]:
    """The sockets of ``bound`` reachable from beyond this host: not 127.0.0.1, not multicast."""
    def local(addr):
        ip = ipaddress.ip_address(addr)
        ip = getattr(ip, 'ipv4_mapped', None) or ip
        return ip == LOOPBACK or ip.is_multicast
    return sorted(s for s in bound if not local(s[0]))


def stack_nodes(root: int) -> dict[int, str]:
    """``{pid: node}`` of the descendants of ``root`` that run a node of NODES: its module
    (``python -m``, soft-arm-launch) or its executable (``ros2 launch``)."""
    parent, cmdline = {}, {}
    for proc in Path('/proc').iterdir():
        if proc.name.isdigit():
            try:
                parent[int(proc.name)] = int((proc / 'stat').read_text().rsplit(')', 1)[1].split()[1])
                cmdline[int(proc.name)] = (proc / 'cmdline').read_bytes().split(b'\0')
            except (FileNotFoundError, ProcessLookupError, IndexError):
                continue
    modules = {key.encode(): name for name, (script, module) in NODES.items()
               for key in (module, script)}

    def below(pid):
        while pid in parent and pid != root:
            pid = parent[pid]
        return pid == root
    return {pid: modules[key] for pid, args in cmdline.items() if pid != root and below(pid)
            for key in (arg.rsplit(b'/', 1)[-1] for arg in args) if key in modules}


def test_the_check_sees_a_socket_on_every_interface():
    # the check itself: a socket on 0.0.0.0 is exposed, one on 127.0.0.1 is not
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as anywhere, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as loopback:
        anywhere.bind(('0.0.0.0', 0))
        loopback.bind(('127.0.0.1', 0))
        mine = udp_sockets(os.getpid())
        assert {anywhere.getsockname(), loopback.getsockname()} <= mine
        assert anywhere.getsockname() in exposed(mine)
        assert loopback.getsockname() not in exposed(mine)
    assert exposed({('239.255.0.1', 7400), ('::ffff:127.0.0.1', 1)}) == []
    assert exposed({('::', 1), ('192.0.2.2', 2)}) == [('192.0.2.2', 2), ('::', 1)]


def test_the_profile_comes_with_its_own_discovery_range():
    profile = str(CONFIG / DDS_PROFILE)
    assert dds_env(CONFIG, {}) == {DDS_PROFILE_ENV: profile, **DDS_RANGE_ENV}
    assert DDS_RANGE_ENV['ROS_AUTOMATIC_DISCOVERY_RANGE'] != 'LOCALHOST'
    assert dds_env(CONFIG, {'ROS_LOCALHOST_ONLY': '1'})['ROS_LOCALHOST_ONLY'] == '0'
    assert dds_env(CONFIG, {DDS_PROFILE_ENV: '/mine.xml'}) == {}      # a user's: theirs
    assert dds_env(ROOT / 'test', {}) == {}                         # no profile there


NODE = "import rclpy, sys; rclpy.init(); n = rclpy.create_node('probe'); print('ready', " \
       "flush=True); sys.stdin.read()"


def one_node_sockets(env) -> set[tuple[str, int]]:
    """The UDP sockets of a process with one rclpy node (its participant) under ``env``."""
    proc = subprocess.Popen([sys.executable, '-c', NODE], env=env, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == 'ready'   # the participant exists
        return udp_sockets(proc.pid)
    finally:
        proc.communicate('', timeout=60)


@pytest.mark.parametrize('range_', ['stack', 'LOCALHOST'])
def test_one_participant_with_the_profile(ros_domain, monkeypatch, range_):
    # With the stack's environment every socket is on 127.0.0.1. The same profile with the
    # LOCALHOST range is not: rmw_fastrtps (Jazzy) then appends a shared-memory and a UDPv4
    # transport without an allowlist to the profile's, whose send sockets bind 0.0.0.0 and
    # each interface's address — why dds_env sets a range of its own.
    monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
    env = dict(os.environ, **dds_env(CONFIG, {}))
    if range_ == 'LOCALHOST':
        env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    bound = one_node_sockets(env)
    assert any(addr == '127.0.0.1' for addr, _ in bound), bound
    if range_ == 'stack':
        assert exposed(bound) == [], bound
    else:
        assert '0.0.0.0' in {addr for addr, _ in exposed(bound)}, bound


def test_every_socket_of_the_stack_is_on_loopback(tmp_path, ros_domain, monkeypatch):
    # the four-node stack in lockstep, the stack's own profile and environment
    monkeypatch.delenv(DDS_PROFILE_ENV, raising=False)
    monkeypatch.delenv('ROS_LOCALHOST_ONLY', raising=False)
    log = tmp_path / 'launch.log'
    with open(log, 'w') as out:
        proc = subprocess.Popen(
            [sys.executable, '-m', 'soft_arm_control.bringup.bringup', 'planar_circle',
             '--lockstep', '--duration', '1', '--no-realtime', '--bag-dir', str(tmp_path),
             '--run-name', 'lo'], stdout=out, stderr=subprocess.STDOUT)
        seen: dict[str, set] = {}
        deadline = time.monotonic() + 240
        while proc.poll() is None and time.monotonic() < deadline:   # until the run ends
            for pid, node in stack_nodes(proc.pid).items():
                try:
                    seen.setdefault(node, set()).update(udp_sockets(pid))
                except (FileNotFoundError, ProcessLookupError):   # it has just exited
                    pass
            time.sleep(0.05)
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    assert proc.returncode == 0, log.read_text()[-3000:]
    assert set(seen) == set(NODES) - {'estimator'}, seen      # exact sensing: none
    for node, bound in seen.items():
        # every participant: discovery and user unicast receive, at least one send socket
        assert len(bound) >= 3, (node, bound)
    leaks = {node: exposed(bound) for node, bound in seen.items() if exposed(bound)}
    assert leaks == {}, f'bound beyond 127.0.0.1: {leaks}'
