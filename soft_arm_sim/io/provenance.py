"""What made a run, stored with its bag: ``provenance.json`` and ``metadata.yaml``'s
``custom_data`` (rosbag2 custom data is str → str, so the values are JSON strings).

* ``soft_arm.provenance`` — :func:`provenance`: config, its files, git commit, versions,
  command line, host, start time; written once when the bag is created.
* ``soft_arm.recorder`` — the recorder's own account, rewritten with every
  ``metadata.yaml``: messages per topic, gaps found in the stamps (lost messages), the
  write failure that ended the recording (if any). See :mod:`soft_arm_sim.recording.recorder_node`.
"""
from __future__ import annotations

import json
import os
import platform
import socket
import subprocess
import sys
from datetime import datetime, timezone
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Iterable

import yaml

PROVENANCE_KEY = 'soft_arm.provenance'
RECORDER_KEY = 'soft_arm.recorder'
PROVENANCE_FILE = 'provenance.json'


def _git_commit(where: Path) -> str:
    try:
        out = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=where, capture_output=True,
                             text=True, timeout=5, check=False)
        return out.stdout.strip() if out.returncode == 0 else ''
    except (OSError, subprocess.SubprocessError):
        return ''


def _version(dist: str) -> str:
    try:
        return importlib_metadata.version(dist)
    except importlib_metadata.PackageNotFoundError:
        return ''


def provenance(config: dict | None = None, config_files: Iterable[str] = (),
               argv: list[str] | None = None) -> dict:
    """What made this run: merged ``config``, its files, git commit of the source tree
    (empty if not a git checkout), package versions, command line, host, start time (UTC)."""
    root = Path(__file__).resolve().parents[2]
    return {
        'config': dict(config or {}),
        'config_files': [str(f) for f in config_files],
        'git_commit': _git_commit(root),
        'versions': {'python': platform.python_version(),
                     **{d: _version(d) for d in ('numpy', 'scipy', 'pin', 'rosbags',
                                                 'ros-jazzy-rclpy', 'soft_arm')}},
        'command_line': list(sys.argv if argv is None else argv),
        'hostname': socket.gethostname(),
        'pid': os.getpid(),
        'start_time': datetime.now(timezone.utc).isoformat(),
    }


def _custom_data(base: Path) -> dict:
    meta = base / 'metadata.yaml'
    if not meta.exists():
        return {}
    try:
        info = yaml.safe_load(meta.read_text()).get('rosbag2_bagfile_information', {})
    except (yaml.YAMLError, AttributeError, OSError):
        return {}
    return info.get('custom_data') or {}


def _base(path: str | os.PathLike) -> Path:
    path = Path(path)
    return path if path.is_dir() else path.parent


def read_metadata(path: str | os.PathLike) -> dict:
    """The provenance dict of a bag (``provenance.json``, else the metadata's custom data);
    ``{}`` if the bag has none."""
    base = _base(path)
    prov = base / PROVENANCE_FILE
    if prov.exists():
        try:
            return json.loads(prov.read_text())
        except (ValueError, OSError):
            pass                                    # e.g. cut short by a full disk
    custom = _custom_data(base)
    return json.loads(custom[PROVENANCE_KEY]) if PROVENANCE_KEY in custom else {}


def read_recorder_status(path: str | os.PathLike) -> dict:
    """The recorder's account of a bag (``custom_data['soft_arm.recorder']``: messages,
    gaps per topic, the write failure), ``{}`` if absent (bags of other writers)."""
    custom = _custom_data(_base(path))
    try:
        return json.loads(custom[RECORDER_KEY]) if RECORDER_KEY in custom else {}
    except ValueError:
        return {}
