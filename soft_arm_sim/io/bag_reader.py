"""Reading rosbag2 bags raw (no rclpy): split or single-file, MCAP or sqlite3.

:func:`iter_raw` accepts a split or single-file bag directory, a directory of segments
without ``metadata.yaml`` (e.g. a recorder killed before its first segment closed) and a
bare ``.mcap``/``.db3`` file. A segment that cannot be read (truncated, no footer, the
open segment after SIGKILL or a full disk) is skipped with ``warnings.warn`` naming the
file; a segment damaged past its index is read up to the damage.
"""
from __future__ import annotations

import heapq
import os
import warnings
from pathlib import Path
from typing import Iterable, Iterator

import yaml
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

from soft_arm_sim.io.topics import contract_name

_READERS = {'.mcap': McapReader, '.db3': Sqlite3Reader}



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


def _namespace(path: Path) -> str:
    """The namespace the recorder ran in (its provenance), '/' for other bags."""
    from soft_arm_sim.io.provenance import read_metadata
    return read_metadata(path if path.is_dir() else path.parent).get('namespace') or '/'


def _iter_storage(path: Path, reader, topics, ns: str = '/'
                  ) -> Iterator[tuple[str, str, int, bytes]]:
    try:
        names = {c.id: contract_name(c.topic, ns) for c in reader.connections}
        conns = [c for c in reader.connections if topics is None or names[c.id] in topics]
        if not conns:
            return
        for conn, t, raw in reader.messages(conns):
            yield names[conn.id], conn.msgtype, t, raw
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
    ns = _namespace(path)
    streams = [_iter_storage(p, r, wanted, ns) for p, r in opened]
    if disjoint:
        for s in streams:
            yield from s
    else:
        yield from heapq.merge(*streams, key=lambda m: m[2])


def bag_info(path: str | os.PathLike) -> dict:
    """Summary of the readable segments: ``{'files': [...], 'topics': {name: (type,
    count)}, 'message_count', 'start_ns', 'end_ns'}`` (unreadable segments warn)."""
    topics: dict[str, list] = {}
    files, start, end = [], 2**63 - 1, 0
    ns = _namespace(Path(path))
    for p in _segment_files(Path(path)):
        r = _open_storage(p)
        if r is None:
            continue
        files.append(str(p))
        for c in r.connections:
            entry = topics.setdefault(contract_name(c.topic, ns), [c.msgtype, 0])
            entry[1] += c.msgcount
        if r.metadata.message_count:
            start, end = min(start, r.metadata.start_time), max(end, r.metadata.end_time - 1)
        r.close()
    return {'files': files, 'topics': {t: tuple(v) for t, v in topics.items()},
            'message_count': sum(v[1] for v in topics.values()),
            'start_ns': start if end else 0, 'end_ns': end}
