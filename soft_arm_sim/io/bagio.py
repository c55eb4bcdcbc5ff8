"""rosbag2 bags: segmented raw writer, raw reader, provenance (no rclpy import).

Bag layout (the standard rosbag2 split layout, readable by ``rosbags`` and ``ros2 bag info``)::

    bags/<run>/
        metadata.yaml      rosbag2 v9 metadata; rewritten (atomically) each time a segment
                           closes, so it always lists exactly the closed segments
        provenance.json    config, git commit, versions, command line, host, start time
        <run>_0.mcap       closed segments (or <run>_<i>.db3 with storage sqlite3)
        <run>_1.mcap
        <run>_2/<run>_2.mcap   the segment being written; moved up when it closes

Messages are stored as the raw CDR bytes received from DDS, with the receive time as the
log time (ns since the epoch). The provenance is also in ``metadata.yaml`` as
``custom_data['soft_arm.provenance']`` (a JSON string; rosbag2 custom data is str → str).

Reading (:func:`iter_raw`) accepts a split or single-file bag directory, a directory of
segments without ``metadata.yaml`` (e.g. a recorder killed before its first segment
closed) and a bare ``.mcap``/``.db3`` file, MCAP or sqlite3. A segment that cannot be read
(truncated, no footer, the open segment after SIGKILL) is skipped with ``warnings.warn``
naming the file.
"""
from __future__ import annotations

import heapq
import json
import os
import platform
import shutil
import socket
import subprocess
import sys
import time
import warnings
from datetime import datetime, timezone
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, \
    QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader
from rosbags.typesys import Stores, get_typestore

PROVENANCE_KEY = 'soft_arm.provenance'
PROVENANCE_FILE = 'provenance.json'
STORAGES = {'mcap': ('.mcap', StoragePlugin.MCAP), 'sqlite3': ('.db3', StoragePlugin.SQLITE3)}
_READERS = {'.mcap': McapReader, '.db3': Sqlite3Reader}
_VERSION = 9

_typestore = None


def typestore():
    """The rosbags type store of ROS 2 Jazzy message types (built once)."""
    global _typestore
    if _typestore is None:
        _typestore = get_typestore(Stores.ROS2_JAZZY)
    return _typestore


def deserialize(raw: bytes | memoryview, msgtype: str) -> Any:
    """CDR bytes → rosbags message object (fields named as in the .msg, e.g. ``.position``)."""
    return typestore().deserialize_cdr(raw, msgtype)


def serialize(msg: Any, msgtype: str) -> bytes:
    """rosbags message object → CDR bytes (little endian), as DDS sends them."""
    return bytes(typestore().serialize_cdr(msg, msgtype))


def transient_local_qos(depth: int = 1) -> Qos:
    """The offered QoS of a latched topic (robot_description), for ``metadata.yaml``."""
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE,
               QosDurability.TRANSIENT_LOCAL, QosTime(0, 0), QosTime(0, 0),
               QosLiveliness.AUTOMATIC, QosTime(0, 0), False)


# --------------------------------------------------------------------------- provenance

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


# --------------------------------------------------------------------------- writing

class SegmentedBagWriter:
    """Writes raw CDR messages into a split rosbag2 bag directory ``path``.

    ``topics`` maps topic name → type (``'sensor_msgs/msg/JointState'``), ``qos`` optionally
    topic → rosbags ``Qos`` (offered profile stored in the metadata, e.g. transient local).
    A new segment starts when the open one is ``segment_s`` seconds of wall time old
    (checked on every :meth:`write` and by :meth:`poll`); empty segments are never closed
    into files. ``metadata`` (provenance dict) is stored in ``provenance.json`` and in every
    ``metadata.yaml``. Use as a context manager or call :meth:`close` (idempotent).
    """

    def __init__(self, path: str | os.PathLike, storage: str = 'mcap', segment_s: float = 10.0,
                 topics: dict[str, str] | None = None, metadata: dict | None = None,
                 qos: dict[str, Qos] | None = None, clock: Callable[[], float] = time.monotonic):
        if storage not in STORAGES:
            raise ValueError(f'storage must be one of {", ".join(STORAGES)}, got {storage!r}')
        if not segment_s > 0:
            raise ValueError(f'segment_s must be > 0 s, got {segment_s!r}')
        self.path = Path(path)
        if self.path.exists() and any(self.path.iterdir()):
            raise FileExistsError(f'{self.path} exists and is not empty, not overwriting')
        self.storage = storage
        self.suffix, self._plugin = STORAGES[storage]
        self.segment_s = float(segment_s)
        self.topics = dict(topics or {})
        self.qos = dict(qos or {})
        self.metadata = dict(metadata or {})
        self._clock = clock
        self._custom = {PROVENANCE_KEY: json.dumps(self.metadata, default=str)}
        self.closed: list[dict] = []          # per closed segment: path, times, counts
        self.totals = {t: 0 for t in self.topics}
        self._writer: Writer | None = None
        self._conns: dict = {}
        self._seg_index = 0
        self._seg_opened = 0.0
        self._seg_count = 0
        self._seg_start = self._seg_end = 0
        self._seg_counts: dict[str, int] = {}
        self.path.mkdir(parents=True, exist_ok=True)
        (self.path / PROVENANCE_FILE).write_text(json.dumps(self.metadata, indent=2,
                                                            default=str) + '\n')
        self._write_metadata()
        self._open_segment()

    # -- segments
    def _segment_name(self, i: int) -> str:
        return f'{self.path.name}_{i}'

    def _open_segment(self) -> None:
        name = self._segment_name(self._seg_index)
        w = Writer(self.path / name, version=_VERSION, storage_plugin=self._plugin)
        w.open()
        for key, value in self._custom.items():
            w.set_custom_data(key, value)
        self._conns = {t: w.add_connection(t, ty, typestore=typestore(),
                                           offered_qos_profiles=[self.qos[t]] if t in self.qos
                                           else [])
                       for t, ty in self.topics.items()}
        self._writer = w
        self._seg_opened = self._clock()
        self._seg_count = 0
        self._seg_counts = {t: 0 for t in self.topics}
        self._seg_start, self._seg_end = 2**63 - 1, 0

    def _close_segment(self) -> None:
        w, self._writer = self._writer, None
        if w is None:
            return
        tmpdir = w.path
        if self._seg_count == 0:
            w.abort()
            shutil.rmtree(tmpdir, ignore_errors=True)
            return
        w.close()
        name = tmpdir.name + self.suffix
        (tmpdir / name).replace(self.path / name)
        shutil.rmtree(tmpdir, ignore_errors=True)
        self.closed.append({'path': name, 'start': self._seg_start,
                            'duration': self._seg_end - self._seg_start,
                            'count': self._seg_count, 'counts': dict(self._seg_counts)})
        for t, c in self._seg_counts.items():
            self.totals[t] += c
        self._seg_index += 1
        self._write_metadata()

    def split(self) -> None:
        """Close the open segment (if it holds messages) and start the next one."""
        if self._writer is None:
            raise ValueError('bag writer is closed')
        if self._seg_count:
            self._close_segment()
            self._open_segment()

    def poll(self) -> None:
        """Close the open segment if it is older than ``segment_s`` (call from a timer)."""
        if self._writer is not None and self._seg_count and \
                self._clock() - self._seg_opened >= self.segment_s:
            self.split()

    def write(self, topic: str, log_time_ns: int, raw: bytes | memoryview) -> None:
        """Append one raw CDR message of ``topic`` (a key of ``topics``) at ``log_time_ns``."""
        w = self._writer
        if w is None:
            raise ValueError('bag writer is closed')
        if self._seg_count and self._clock() - self._seg_opened >= self.segment_s:
            self.split()
            w = self._writer
        w.write(self._conns[topic], log_time_ns, raw)
        self._seg_count += 1
        self._seg_counts[topic] += 1
        if log_time_ns < self._seg_start:
            self._seg_start = log_time_ns
        if log_time_ns > self._seg_end:
            self._seg_end = log_time_ns

    @property
    def message_count(self) -> int:
        """Messages written so far (closed segments and the open one)."""
        return sum(c['count'] for c in self.closed) + self._seg_count

    def close(self) -> None:
        """Close the open segment and write the final ``metadata.yaml``."""
        self._close_segment()

    def __enter__(self) -> 'SegmentedBagWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- metadata.yaml
    def _write_metadata(self) -> None:
        files = self.closed
        count = sum(f['count'] for f in files)
        start = min((f['start'] for f in files), default=0)
        end = max((f['start'] + f['duration'] for f in files), default=0)
        info = {
            'version': _VERSION,
            'storage_identifier': self.storage,
            'relative_file_paths': [f['path'] for f in files],
            'duration': {'nanoseconds': max(0, end - start)},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': {
                    'name': t, 'type': ty, 'serialization_format': 'cdr',
                    'offered_qos_profiles': dump_qos_v9([self.qos[t]] if t in self.qos else []),
                    'type_description_hash': typestore().hash_rihs01(ty)},
                 'message_count': self.totals[t]}
                for t, ty in self.topics.items()],
            'compression_format': '',
            'compression_mode': '',
            'files': [{'path': f['path'],
                       'starting_time': {'nanoseconds_since_epoch': f['start']},
                       'duration': {'nanoseconds': f['duration']},
                       'message_count': f['count']} for f in files],
            'custom_data': dict(self._custom),
            'ros_distro': 'jazzy',
        }
        tmp = self.path / 'metadata.yaml.tmp'
        tmp.write_text(yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False))
        tmp.replace(self.path / 'metadata.yaml')


# --------------------------------------------------------------------------- reading

def _segment_files(path: Path) -> list[Path]:
    """The storage files of a bag: those ``metadata.yaml`` lists, in order, then any other
    segment file in the directory or one level below (unclosed segments)."""
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise FileNotFoundError(f'no bag at {path}')
    listed: list[Path] = []
    meta = path / 'metadata.yaml'
    if meta.exists():
        try:
            info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
            listed = [path / Path(p).name for p in info.get('relative_file_paths') or []]
        except (yaml.YAMLError, KeyError, TypeError) as exc:
            warnings.warn(f'{meta}: unreadable metadata ({exc}); scanning the directory',
                          stacklevel=3)
    found = [p for p in sorted(path.iterdir()) + sorted(path.glob('*/*'))
             if p.suffix in _READERS and p.is_file()]
    extra = sorted((p for p in found if p not in listed), key=_segment_order)
    return listed + extra


def _segment_order(p: Path) -> tuple:
    stem = p.stem.rsplit('_', 1)
    return (int(stem[1]) if len(stem) == 2 and stem[1].isdigit() else -1, str(p))


def _open_storage(path: Path):
    """An open rosbags storage reader for one file, or None (with a warning) if unreadable."""
    reader = _READERS[path.suffix](path)
    try:
        reader.open()
        return reader
    except Exception as exc:  # noqa: BLE001 - any failure of one segment must not stop a read
        warnings.warn(f'skipping unreadable bag segment {path}: {type(exc).__name__}: {exc}',
                      stacklevel=4)
        return None


def _iter_storage(path: Path, reader, topics) -> Iterator[tuple[str, str, int, bytes]]:
    try:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        for conn, t, raw in reader.messages(conns):
            yield conn.topic, conn.msgtype, t, raw
    except Exception as exc:  # noqa: BLE001
        warnings.warn(f'bag segment {path} is damaged, stopped reading it: '
                      f'{type(exc).__name__}: {exc}', stacklevel=3)
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001
            pass


def iter_raw(path: str | os.PathLike, topics: Iterable[str] | None = None
             ) -> Iterator[tuple[str, str, int, bytes]]:
    """``(topic, msgtype, log_time_ns, raw_cdr)`` of every message, in log-time order.

    ``topics`` (names as recorded, e.g. ``'joint_states'``) filters; None: all. Segments
    whose time ranges do not overlap are read one after the other (no merge cost)."""
    path = Path(path)
    wanted = None if topics is None else set(topics)
    opened = [(p, r) for p in _segment_files(path) if (r := _open_storage(p)) is not None]
    spans = [(r.metadata.start_time, r.metadata.end_time) for _, r in opened]
    disjoint = all(spans[i][1] <= spans[i + 1][0] or spans[i][0] > spans[i][1]
                   for i in range(len(spans) - 1))
    streams = [_iter_storage(p, r, wanted) for p, r in opened]
    if disjoint:
        for s in streams:
            yield from s
    else:
        yield from heapq.merge(*streams, key=lambda m: m[2])


def read_metadata(path: str | os.PathLike) -> dict:
    """The provenance dict of a bag (``provenance.json``, else the metadata's custom data);
    ``{}`` if the bag has none."""
    path = Path(path)
    base = path if path.is_dir() else path.parent
    prov = base / PROVENANCE_FILE
    if prov.exists():
        return json.loads(prov.read_text())
    meta = base / 'metadata.yaml'
    if meta.exists():
        info = yaml.safe_load(meta.read_text()).get('rosbag2_bagfile_information', {})
        custom = info.get('custom_data') or {}
        if PROVENANCE_KEY in custom:
            return json.loads(custom[PROVENANCE_KEY])
    return {}


def bag_info(path: str | os.PathLike) -> dict:
    """Summary of the readable segments: ``{'files': [...], 'topics': {name: (type,
    count)}, 'message_count', 'start_ns', 'end_ns'}`` (unreadable segments warn)."""
    topics: dict[str, list] = {}
    files, start, end = [], 2**63 - 1, 0
    for p in _segment_files(Path(path)):
        r = _open_storage(p)
        if r is None:
            continue
        files.append(str(p))
        for c in r.connections:
            entry = topics.setdefault(c.topic, [c.msgtype, 0])
            entry[1] += c.msgcount
        if r.metadata.message_count:
            start, end = min(start, r.metadata.start_time), max(end, r.metadata.end_time - 1)
        r.close()
    return {'files': files, 'topics': {t: tuple(v) for t, v in topics.items()},
            'message_count': sum(v[1] for v in topics.values()),
            'start_ns': start if end else 0, 'end_ns': end}
