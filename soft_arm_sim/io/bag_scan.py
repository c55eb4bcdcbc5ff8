"""Counts, times and stamps of every topic of a bag without decoding its messages (no rclpy).

:func:`scan` gives per topic the type, the message count, the first and last log time and
the stamps of the first and last message (by log time), every stamp of the topics in
``all_stamps`` (``joint_states``: its gaps), and the raw messages of the topics in
``keep`` (``/diagnostics``: a few thousand in a 10-min bag). A stamp is the header stamp
(or a Clock's time) read at CDR byte 4, or, in old bags, the state stamp in a σ's label
(:func:`~soft_arm_sim.io.gaps.stamp_of`); topics without one have none.

Indexed MCAP segments (every closed segment rosbags or rosbag2 writes) are read from
their index: the message index of each chunk gives the log times and the offset of every
message, and the stamps are read at those offsets in bulk (numpy), so the cost is one
pass over the chunk bytes, not a Python object per message. Other segments (sqlite3, an
MCAP without index) are read message by message with
:func:`~soft_arm_sim.io.bag_reader.iter_raw`; both ways give the same figures (tested).
Unreadable segments are skipped with a warning, as :mod:`~soft_arm_sim.io.bag_reader` does.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
from rosbags.rosbag2.storage_mcap import McapReader, decompress

from soft_arm_sim.io import bag_reader
from soft_arm_sim.io.gaps import header_stamp_ns, stamp_of
from soft_arm_sim.io.topics import contract_name

_MESSAGE_HEAD = 1 + 8 + 2 + 4 + 8 + 8   # opcode, length, channel, sequence, log, publish time
_STAMP_AT = _MESSAGE_HEAD + 4           # after the CDR encapsulation header
_U64 = struct.Struct('<Q')


def has_header(msgtype: str) -> bool:
    """True if ``msgtype``'s first field is a std_msgs/Header, or it is a Clock: its time
    sits at CDR byte 4 (False for types the Jazzy type store does not know)."""
    from soft_arm_sim.io.bagio import typestore
    if msgtype == 'rosgraph_msgs/msg/Clock':
        return True
    try:
        fields = typestore().fielddefs[msgtype][1]
    except KeyError:
        return False
    return bool(fields) and fields[0][0] == 'header'


def stamp_reader(topic: str, msgtype: str) -> Callable | None:
    """raw CDR → stamp (ns) or None for ``topic``, None if its messages carry no stamp."""
    read = stamp_of(topic, msgtype)
    if read is not None:
        return read
    return header_stamp_ns if has_header(msgtype) else None


@dataclass
class TopicScan:
    """What :func:`scan` found of one topic (times in ns; stamps None when there are none)."""
    msgtype: str
    count: int = 0
    first_log_ns: int | None = None
    last_log_ns: int | None = None
    first_stamp_ns: int | None = None
    last_stamp_ns: int | None = None
    parts: list = field(default_factory=list, repr=False)    # (log, stamp) arrays, segments
    raws: list = field(default_factory=list, repr=False)     # (log, bytes) of kept topics

    def add(self, logs: np.ndarray, first_stamp, last_stamp) -> None:
        """Merge the log times of one segment's messages and its first/last stamps."""
        if len(logs):
            self._span(len(logs), int(logs.min()), first_stamp, int(logs.max()), last_stamp)

    def merge(self, other: 'TopicScan') -> None:
        """Merge what ``other`` found (another segment) into this one."""
        if other.count:
            self._span(other.count, other.first_log_ns, other.first_stamp_ns,
                       other.last_log_ns, other.last_stamp_ns)
        self.parts += other.parts
        self.raws += other.raws

    def _span(self, n: int, lo: int, first_stamp, hi: int, last_stamp) -> None:
        self.count += n
        if self.first_log_ns is None or lo < self.first_log_ns:
            self.first_log_ns, self.first_stamp_ns = lo, first_stamp
        if self.last_log_ns is None or hi >= self.last_log_ns:
            self.last_log_ns, self.last_stamp_ns = hi, last_stamp

    def stamps(self) -> np.ndarray:
        """Every stamp (ns, int64) in log-time order (topics of ``all_stamps``); −1: none."""
        if not self.parts:
            return np.zeros(0, np.int64)
        logs = np.concatenate([p[0] for p in self.parts])
        stamps = np.concatenate([p[1] for p in self.parts])
        return stamps[np.argsort(logs, kind='stable')]


def scan(path: str | os.PathLike, all_stamps: Iterable[str] = (), keep: Iterable[str] = ()
         ) -> tuple[dict[str, TopicScan], list[str], list[str]]:
    """({topic (contract name): :class:`TopicScan`}, segment files read, segment files
    found: listed in ``metadata.yaml`` or not) of the bag at ``path`` (see the module)."""
    path = Path(path)
    ns = bag_reader._namespace(path)
    all_stamps, keep = set(all_stamps), set(keep)
    topics: dict[str, TopicScan] = {}
    files, found = [], bag_reader._segment_files(path)
    for seg in found:
        reader = bag_reader._open_storage(seg)
        if reader is None:
            continue
        files.append(str(seg))
        names = {c.id: (contract_name(c.topic, ns), c.msgtype) for c in reader.connections}
        for name, msgtype in names.values():
            topics.setdefault(name, TopicScan(msgtype))
        indexed = isinstance(reader, McapReader) and bool(reader.chunks)
        try:
            if indexed:                # into a scratch dict: a failure half-way adds nothing
                got = {name: TopicScan(ty) for name, ty in names.values()}
                _scan_mcap(seg, reader, names, got, all_stamps, keep)
                for name, entry in got.items():
                    topics[name].merge(entry)
        except (ValueError, IndexError, struct.error, OSError):
            indexed = False           # an index that does not fit its file: message by message
        finally:
            reader.close()
        if not indexed:
            _scan_messages(seg, topics, all_stamps, keep)
    return topics, files, [str(f) for f in found]


def _scan_messages(seg: Path, topics: dict, all_stamps: set, keep: set) -> None:
    """One segment, message by message (any storage)."""
    acc: dict[str, list] = {}       # topic: [logs, stamps, (log, raw) first, last, read]
    for topic, msgtype, log_ns, raw in bag_reader.iter_raw(seg):
        a = acc.get(topic)
        if a is None:
            a = acc[topic] = [[], [], (log_ns, raw), (log_ns, raw), stamp_reader(topic, msgtype)]
        a[0].append(log_ns)
        if topic in all_stamps and a[4] is not None:
            a[1].append(-1 if (s := a[4](raw)) is None else s)
        if log_ns < a[2][0]:
            a[2] = (log_ns, raw)
        if log_ns >= a[3][0]:
            a[3] = (log_ns, raw)
        if topic in keep:
            topics[topic].raws.append((log_ns, bytes(raw)))
    for topic, (logs, stamps, first, last, read) in acc.items():
        logs = np.asarray(logs, np.int64)
        if stamps:
            topics[topic].parts.append((logs, np.asarray(stamps, np.int64)))
        stamp = (lambda r: None) if read is None else read
        topics[topic].add(logs, stamp(first[1]), stamp(last[1]))


def _int(v) -> int | None:
    return None if v < 0 else int(v)


def _scan_mcap(seg: Path, reader: McapReader, names: dict, topics: dict, all_stamps: set,
               keep: set) -> None:
    """One indexed MCAP segment from its chunk and message indexes (see the module)."""
    blob = seg.read_bytes()              # one segment: ≈ 11 MB per 10 s of a 1-kHz run
    per: dict[int, list] = {cid: [] for cid in names}   # (logs, offsets, records) per chunk
    for chunk in reader.chunks:
        records = _chunk_records(blob, chunk)
        for cid, at in chunk.message_index_offsets.items():
            if cid not in per or blob[at] != 0x07:
                raise ValueError(f'no message index at {at}')
            n = int.from_bytes(blob[at + 11:at + 15], 'little') // 16
            pairs = np.frombuffer(blob, '<u8', 2 * n, at + 15).reshape(n, 2).astype(np.int64)
            if n:
                per[cid].append((pairs[:, 0], pairs[:, 1], records))
    stats = reader.statistics
    if stats is not None and sum(len(c[0]) for cs in per.values() for c in cs) != \
            stats.message_count:
        raise ValueError('the message indexes do not hold every message')
    for cid, chunks in per.items():
        if chunks:
            _add_channel(topics[names[cid][0]], *names[cid], chunks, all_stamps, keep)


def _add_channel(entry: TopicScan, name: str, msgtype: str, chunks: list, all_stamps: set,
                 keep: set) -> None:
    """Merge one channel's messages of one MCAP segment into ``entry``."""
    read = stamp_reader(name, msgtype)
    logs = np.concatenate([c[0] for c in chunks])
    where = np.concatenate([np.full(len(c[0]), i) for i, c in enumerate(chunks)])
    offs = np.concatenate([c[1] for c in chunks])
    order = np.argsort(logs, kind='stable')

    def data(i):
        rec, o = chunks[where[i]][2], int(offs[i])
        return rec[o + _MESSAGE_HEAD:o + 9 + _U64.unpack_from(rec, o + 1)[0]]
    if name in all_stamps and read is not None:
        st = (_bulk_stamps(chunks) if read is header_stamp_ns else
              np.array([-1 if (s := read(data(i))) is None else s for i in range(len(logs))],
                       np.int64))
        entry.parts.append((logs, st))
        entry.add(logs, _int(st[order[0]]), _int(st[order[-1]]))
    else:
        stamp = (lambda i: None) if read is None else (lambda i: read(data(i)))
        entry.add(logs, stamp(order[0]), stamp(order[-1]))
    if name in keep:
        entry.raws += [(int(logs[i]), bytes(data(i))) for i in order]


def _chunk_records(blob: bytes, chunk) -> memoryview | bytes:
    """The (uncompressed) records of one chunk."""
    start = chunk.chunk_start_offset + 9 + 40 + len(chunk.compression)
    raw = memoryview(blob)[start:start + chunk.compressed_size]
    if len(raw) != chunk.compressed_size:
        raise ValueError('chunk past the end of the file')
    if not chunk.compression:
        return raw
    return decompress(bytes(raw), chunk.compression, chunk.uncompressed_size, 0)


def _bulk_stamps(chunks: list) -> np.ndarray:
    """Header stamps (ns) of every message, chunk by chunk, read at their offsets; −1 for
    a message too short to hold one."""
    out = []
    for _, offs, records in chunks:
        buf = np.frombuffer(records, np.uint8)
        if len(offs) and offs.max() + _STAMP_AT + 8 > len(buf):
            raise ValueError('message past the end of its chunk')
        size = _gather(buf, offs + 1, 8).view('<u8')[:, 0].astype(np.int64) - (_MESSAGE_HEAD - 9)
        b = _gather(buf, offs + _STAMP_AT, 8)
        ns = b[:, :4].copy().view('<i4')[:, 0].astype(np.int64) * 1_000_000_000 \
            + b[:, 4:].copy().view('<u4')[:, 0]
        out.append(np.where(size >= 12, ns, -1))
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def _gather(buf: np.ndarray, at: np.ndarray, n: int) -> np.ndarray:
    """The ``n`` bytes at each offset ``at`` of ``buf``, one row each (contiguous)."""
    return np.ascontiguousarray(buf[at[:, None] + np.arange(n)])
