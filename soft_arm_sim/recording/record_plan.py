"""What the recorder records and where (pure, no rclpy): its parameters, the topics and their
types, the bag's folder, the run's configuration stored in the provenance."""
from __future__ import annotations

import importlib
import os
from datetime import datetime
from pathlib import Path

from soft_arm_sim.config.param_files import addressed_nodes, load_param_files, node_overrides
from soft_arm_sim.config.params import ConfigError, Param, check_sections, parse_overrides
from soft_arm_sim.io.bag_writer import STORAGES
from soft_arm_sim.io.topics import RECORDED, ROBOT_DESCRIPTION, TYPES

RECORDER_PARAMS = [
    Param('topics', list(RECORDED), 'topics to record (contract names); a topic outside '
          'the contract as name:pkg/msg/Type'),
    Param('bag_dir', 'bags', 'folder the run folder is created in'),
    Param('run_name', '', "bag folder name; '' = run_YYYYmmdd_HHMMSS (local time)"),
    Param('storage', 'mcap', 'rosbag2 storage plugin', choices=tuple(STORAGES)),
    Param('segment_s', 10.0, 'wall time per bag segment (file), s', lo=0.01, hi=86400.0),
    Param('config_files', [''], 'parameter files of the run (stored in the provenance)'),
    Param('overrides', [''], 'key=value overrides of the run (stored in the provenance)'),
    Param('experiment', '', 'experiment name (stored in the provenance)'),
    Param('poll_period_s', 0.01, 'period of taking the queued messages, s (the queues hold '
          'queue_depth messages per topic)', lo=1e-4, hi=1.0),
    Param('queue_depth', 2000, 'per-topic subscription queue (KEEP_LAST), messages: absorbs '
          'stalls of the recorder (2 s at 1 kHz)', lo=1, hi=1_000_000),
    Param('drain_s', 3.0, 'on SIGINT/SIGTERM keep taking queued messages until none came '
          'for 50 ms, at most this long, s', lo=0.0, hi=60.0),
    Param('min_free_mb', 3.0, 'stop recording (cleanly: the open segment closed) when less '
          'than this (and the open MCAP chunk, ≤ 1 MiB in memory) is free on the bag\'s disk, '
          'MiB; 0: only on a write error', lo=0.0, hi=1e6),
    Param('diagnostics_rate_hz', 1.0, '/diagnostics rate (wall), Hz', lo=0.01, hi=100.0),
]
EXIT_WRITE_FAILED = 4    # exit status after the bag could not be written to its end

LATCHED_TOPICS = {ROBOT_DESCRIPTION}
DRAIN_IDLE_S = 0.05      # after a signal: stop once no message came for this long, s


def topic_types(entries: list[str]) -> dict[str, str]:
    """``{topic: 'pkg/msg/Type'}`` for the ``topics`` parameter (ConfigError naming it)."""
    out = {}
    for entry in entries:
        name, sep, msgtype = entry.partition(':')
        if not sep:
            if name not in TYPES:
                raise ConfigError(f'topics: {name!r} is not a contract topic ('
                                  + ', '.join(TYPES) + '); give it as name:pkg/msg/Type')
            msgtype = TYPES[name]
        if msgtype.count('/') != 2:
            raise ConfigError(f'topics: {entry!r}: type must read pkg/msg/Type')
        out[name] = msgtype
    if not out:
        raise ConfigError('topics: nothing to record')
    return out


def message_class(msgtype: str):
    """The rclpy message class of ``'pkg/msg/Type'`` (ConfigError if not installed)."""
    pkg, _, name = msgtype.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f'topics: message type {msgtype} is not available: {exc}') from None


def bag_path(bag_dir: str, run_name: str) -> Path:
    """``bag_dir/run_name``; ConfigError if ``run_name`` is not one plain folder name (a
    path separator, ``..``, an absolute path would put the bag elsewhere)."""
    run = run_name or datetime.now().strftime('run_%Y%m%d_%H%M%S')
    seps = {os.sep, '/'} | ({os.altsep} if os.altsep else set())
    if any(c in run for c in seps) or run in ('.', '..') or run.startswith('~') or '\0' in run:
        raise ConfigError(f'run_name: {run_name!r} must be one folder name inside bag_dir '
                          '(no path separator, no .., not absolute)')
    return Path(bag_dir).expanduser() / run


def run_config(files: list[str], overrides: list[str]) -> dict:
    """The run's merged configuration per node section of ``files`` (as ``--params-file``
    layers them), the overrides, and each file's text (only ROS parameter files, .yaml)."""
    files = [f for f in files if f]
    for f in files:
        if Path(f).suffix not in ('.yaml', '.yml'):
            raise ConfigError(f'config_files: {f!r} is not a ROS parameter file (.yaml)')
    check_sections(files)
    over = parse_overrides([o for o in overrides if o])
    return {'nodes': {n: {**load_param_files(files, n), **node_overrides(over, n)}
                      for n in addressed_nodes(files)},
            'overrides': over,
            'files': {f: Path(f).read_text(encoding='utf-8') for f in files}}
