"""Segmented rosbag2 writer of raw CDR messages (no rclpy); layout in :mod:`.bagio`.

A write that fails (a full disk, an I/O error) never raises out of :meth:`write`: the
writer closes what it has (the open segment if the storage can still finish it, else it
is left for the reader to skip), writes the final ``metadata.yaml`` and from then on drops
and counts messages; ``failed`` holds the one-line reason. ``min_free_bytes`` makes the
disk-full case clean: when less is free on the bag's file system than the margin plus the
open MCAP chunk still in memory (≤ 1 MiB; checked by :meth:`poll` and by :meth:`write`
after every eighth of the margin written, so a batch written after a stall cannot run past
the margin), the open segment is closed while its last chunk and summary still fit, so
every message written until then stays readable.
"""
from __future__ import annotations

import json
import os
import shutil
import sqlite3
import time
from pathlib import Path
from typing import Callable

import yaml
from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v9

from soft_arm_sim.io.provenance import PROVENANCE_FILE, PROVENANCE_KEY

STORAGES = {'mcap': ('.mcap', StoragePlugin.MCAP), 'sqlite3': ('.db3', StoragePlugin.SQLITE3)}
VERSION = 9
MIN_FREE_BYTES = 3 * 2**20   # default margin: a segment's summary, metadata.yaml, slack
#: rosbags' MCAP writer keeps a chunk in memory until it holds more than this (bytes of its
#: records: a message's is its CDR + 31), then writes it: free space is counted without it
MCAP_CHUNK_BYTES = 2**20
MCAP_RECORD_BYTES = 31
WRITE_ERRORS = (OSError, sqlite3.Error)    # what a full or failing disk raises


def free_bytes(path: Path) -> int:
    """Bytes available to this user on the file system of ``path``."""
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize


class SegmentedBagWriter:
    """Writes raw CDR messages into a split rosbag2 bag directory ``path``.

    ``topics`` maps topic name → type (``'sensor_msgs/msg/JointState'``), ``qos`` optionally
    topic → rosbags ``Qos`` (offered profile stored in the metadata, e.g. transient local).
    A new segment starts when the open one is ``segment_s`` seconds of wall time old
    (checked on every :meth:`write` and by :meth:`poll`); empty segments are never closed
    into files. ``metadata`` (provenance dict) is stored in ``provenance.json`` and in every
    ``metadata.yaml``; :meth:`set_custom` adds further custom data (e.g. the recorder's
    counts). Use as a context manager or call :meth:`close` (idempotent).
    """

    def __init__(self, path: str | os.PathLike, storage: str = 'mcap', segment_s: float = 10.0,
                 topics: dict[str, str] | None = None, metadata: dict | None = None,
                 qos: dict[str, Qos] | None = None, clock: Callable[[], float] = time.monotonic,
                 min_free_bytes: int = 0):
        from soft_arm_sim.io.bagio import typestore
        if storage not in STORAGES:
            raise ValueError(f'storage must be one of {", ".join(STORAGES)}, got {storage!r}')
        if not segment_s > 0:
            raise ValueError(f'segment_s must be > 0 s, got {segment_s!r}')
        self.path = Path(path)
        if self.path.exists() and any(self.path.iterdir()):
            raise FileExistsError(f'{self.path} exists and is not empty, not overwriting')
        self._typestore = typestore()
        self.storage = storage
        self.suffix, self._plugin = STORAGES[storage]
        self.segment_s = float(segment_s)
        self.topics = dict(topics or {})
        self.qos = dict(qos or {})
        self.metadata = dict(metadata or {})
        self.min_free_bytes = int(min_free_bytes)
        self._clock = clock
        self._unchecked = 0                   # bytes written since free space was checked
        self._in_memory = 0                   # MCAP: bytes of the open chunk, not on disk yet
        self._custom = {PROVENANCE_KEY: json.dumps(self.metadata, default=str)}
        self.closed: list[dict] = []          # per closed segment: path, times, counts
        self.totals = {t: 0 for t in self.topics}
        self.failed: str | None = None        # why writing stopped (one line), None: fine
        self.dropped = 0                      # messages given after the failure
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
        w = Writer(self.path / name, version=VERSION, storage_plugin=self._plugin)
        w.open()
        for key, value in self._custom.items():
            w.set_custom_data(key, value)
        self._conns = {t: w.add_connection(t, ty, typestore=self._typestore,
                                           offered_qos_profiles=[self.qos[t]] if t in self.qos
                                           else [])
                       for t, ty in self.topics.items()}
        self._writer = w
        self._seg_opened = self._clock()
        self._in_memory = 0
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
        self._seg_count = 0
        self._seg_index += 1
        self._write_metadata()

    def _fail(self, reason: str) -> None:
        """Stop writing for ``reason``: close the open segment if the storage still can
        (else abort it, its file stays for the reader to skip), final metadata."""
        if self.failed is not None:
            return
        self.failed = reason
        w = self._writer
        try:
            self._close_segment()
        except Exception:  # noqa: BLE001 - the disk is full or failing: keep what is closed
            self._writer = None
            if w is not None:
                try:
                    w.abort()
                except Exception:  # noqa: BLE001
                    pass
            self._seg_count = 0
            self._write_metadata()

    def split(self) -> None:
        """Close the open segment (if it holds messages) and start the next one."""
        if self._writer is None:
            if self.failed is not None:
                return
            raise ValueError('bag writer is closed')
        if self._seg_count:
            try:
                self._close_segment()
                self._open_segment()
            except WRITE_ERRORS as exc:
                self._fail(f'{type(exc).__name__}: {exc}')

    def poll(self) -> None:
        """Close the open segment if it is older than ``segment_s``, and stop cleanly when
        less than ``min_free_bytes`` are free (call from a timer)."""
        if self._writer is None or not self._enough_free():
            return
        if self._seg_count and self._clock() - self._seg_opened >= self.segment_s:
            self.split()

    def _enough_free(self) -> bool:
        """False (and writing stopped cleanly) when less than ``min_free_bytes`` are free."""
        self._unchecked = 0
        if not self.min_free_bytes:
            return True
        try:
            free = free_bytes(self.path)
        except OSError:
            return True
        if free - self._in_memory >= self.min_free_bytes:
            return True
        self._fail(f'disk full: {free / 2**20:.2f} MiB free on {self.path.parent}, '
                   f'less than the {self.min_free_bytes / 2**20:.2f} MiB margin'
                   + (f' and the {self._in_memory / 2**20:.2f} MiB of the open chunk'
                      if self._in_memory else ''))
        return False

    def write(self, topic: str, log_time_ns: int, raw: bytes | memoryview) -> bool:
        """Append one raw CDR message of ``topic`` (a key of ``topics``) at ``log_time_ns``;
        False (and counted in ``dropped``) once writing has failed."""
        w = self._writer
        if w is None:
            if self.failed is not None:
                self.dropped += 1
                return False
            raise ValueError('bag writer is closed')
        if self._seg_count and self._clock() - self._seg_opened >= self.segment_s:
            self.split()
        if self.min_free_bytes and self._unchecked * 8 >= self.min_free_bytes:
            self._enough_free()
        w = self._writer
        if w is None:
            self.dropped += 1
            return False
        try:
            w.write(self._conns[topic], log_time_ns, raw)
        except WRITE_ERRORS as exc:
            self._fail(f'{type(exc).__name__}: {exc}')
            self.dropped += 1
            return False
        self._unchecked += len(raw)
        if self.storage == 'mcap':                       # the chunk rosbags keeps, then writes
            self._in_memory += len(raw) + MCAP_RECORD_BYTES
            if self._in_memory > MCAP_CHUNK_BYTES:
                self._in_memory = 0
        self._seg_count += 1
        self._seg_counts[topic] += 1
        if log_time_ns < self._seg_start:
            self._seg_start = log_time_ns
        if log_time_ns > self._seg_end:
            self._seg_end = log_time_ns
        return True

    @property
    def message_count(self) -> int:
        """Messages written so far (closed segments and the open one)."""
        return sum(c['count'] for c in self.closed) + self._seg_count

    def set_custom(self, key: str, value: dict) -> None:
        """Store ``value`` (JSON) as custom data ``key`` in the next ``metadata.yaml``s."""
        self._custom[key] = json.dumps(value, default=str)

    def close(self) -> None:
        """Close the open segment and write the final ``metadata.yaml``."""
        try:
            self._close_segment()
        except WRITE_ERRORS as exc:
            self._fail(f'{type(exc).__name__}: {exc}')
        else:
            self._write_metadata()

    def __enter__(self) -> 'SegmentedBagWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- metadata.yaml
    def _write_metadata(self) -> None:
        """Rewrite ``metadata.yaml`` atomically; on a write error the previous one stays."""
        files = self.closed
        start = min((f['start'] for f in files), default=0)
        end = max((f['start'] + f['duration'] for f in files), default=0)
        info = {
            'version': VERSION,
            'storage_identifier': self.storage,
            'relative_file_paths': [f['path'] for f in files],
            'duration': {'nanoseconds': max(0, end - start)},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': sum(f['count'] for f in files),
            'topics_with_message_count': [
                {'topic_metadata': {
                    'name': t, 'type': ty, 'serialization_format': 'cdr',
                    'offered_qos_profiles': dump_qos_v9([self.qos[t]] if t in self.qos else []),
                    'type_description_hash': self._typestore.hash_rihs01(ty)},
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
        try:
            tmp.write_text(yaml.safe_dump({'rosbag2_bagfile_information': info},
                                          sort_keys=False))
            tmp.replace(self.path / 'metadata.yaml')
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            if self.failed is None:
                self.failed = f'metadata.yaml: {type(exc).__name__}: {exc}'
