"""Bulk CDR decoding / encoding of the few fixed message layouts of the topic contract.

ROS 2 messages travel and are recorded as CDR: a 4-byte encapsulation header (byte 1 = 1:
little endian), then the fields, each aligned to its size relative to the byte after the
header. For the stamped types of the bag analysis the layout (frame id, joint names, the
float64 blocks) is the same for every message of a run, so one layout is parsed per
distinct structure and all messages of it are decoded at once with numpy
(:func:`decode_groups`: grouped by length, then by every non-numeric byte, so foreign
frames, other joint names or lengths, unparseable bytes form groups of their own that the
caller may skip and count). ``test_analyze`` checks the result against rosbags'
deserializer.
"""
from __future__ import annotations

import struct

import numpy as np

# the float64 blocks decoded per message type
FIELDS = {'sensor_msgs/msg/JointState': ('position', 'velocity', 'effort'),
           'geometry_msgs/msg/PointStamped': ('xyz',),
           'geometry_msgs/msg/Vector3Stamped': ('xyz',),
           'std_msgs/msg/Float64MultiArray': ('data',)}


class _Cursor:
    """Walks a CDR little-endian buffer; offsets are absolute, alignment relative to 4."""

    def __init__(self, raw):
        if len(raw) < 4 or raw[1] != 1:
            raise ValueError('not a little-endian CDR message')
        self.b, self.o = raw, 4

    def align(self, n: int) -> None:
        self.o += (-(self.o - 4)) % n

    def u32(self) -> int:
        self.align(4)
        self.o += 4
        return struct.unpack_from('<I', self.b, self.o - 4)[0]

    def string(self) -> str:
        n = self.u32()
        self.o += n
        return bytes(self.b[self.o - n:self.o - 1]).decode()

    def string_span(self) -> tuple[int, int]:
        """(offset, length) of the next string's characters (no terminator)."""
        n = self.u32()
        self.o += n
        return self.o - n, n - 1

    def doubles(self, n: int | None = None) -> tuple[int, int]:
        """(offset, count) of a float64 block (a sequence: its u32 count first); an empty
        sequence is not aligned (rclpy and rosbags write no padding for it)."""
        n = self.u32() if n is None else n
        if n:
            self.align(8)
        self.o += 8 * n
        return self.o - 8 * n, n


def cdr_layout(raw, msgtype: str) -> dict:
    """Byte layout of one message: ``frame_id``, ``names`` (JointState) and, per numeric
    field of :data:`FIELDS`, ``(offset, count)`` of its float64 block; stamp at 4..12."""
    c = _Cursor(raw)
    c.o = 12
    out = {'frame_id': c.string(), 'size': len(raw)}
    if msgtype == 'sensor_msgs/msg/JointState':
        out['names'] = [c.string() for _ in range(c.u32())]
        for f in FIELDS[msgtype]:
            out[f] = c.doubles()
    elif msgtype in ('geometry_msgs/msg/PointStamped', 'geometry_msgs/msg/Vector3Stamped'):
        out['xyz'] = c.doubles(3)
    else:
        raise ValueError(f'no bulk decoder for {msgtype}')
    return out


def multiarray_layout(raw) -> dict:
    """Layout of a std_msgs/Float64MultiArray (no header): ``dims`` (label, size, stride),
    ``labels`` (offset, length) of each label's characters, ``data`` (offset, count)."""
    c = _Cursor(raw)
    dims, labels = [], []
    for _ in range(c.u32()):
        off, n = c.string_span()
        labels.append((off, n))
        dims.append((bytes(raw[off:off + n]).decode(), c.u32(), c.u32()))
    c.u32()                                          # data_offset
    return {'dims': dims, 'labels': labels, 'data': c.doubles(), 'size': len(raw)}


def _layout(raw, msgtype: str) -> dict | None:
    """The layout of one message, None if its bytes do not parse (truncated, big endian,
    counts past the end)."""
    try:
        lay = (multiarray_layout(raw) if msgtype == 'std_msgs/msg/Float64MultiArray'
               else cdr_layout(raw, msgtype))
    except (ValueError, struct.error, UnicodeDecodeError):
        return None
    ends = [off + 8 * n for f, (off, n) in ((f, lay[f]) for f in FIELDS[msgtype])]
    return lay if max(ends, default=0) <= len(raw) else None


def _variable_mask(lay: dict, msgtype: str, L: int) -> np.ndarray:
    """Bytes that may differ between messages of one structure: the stamp, the float64
    blocks, and for Float64MultiArray the label characters (``sigma@<ns>``) and the
    padding before the data (not zeroed by every serializer)."""
    fixed = np.ones(L, dtype=bool)
    if msgtype != 'std_msgs/msg/Float64MultiArray':
        fixed[4:12] = False
    else:
        for off, n in lay['labels']:
            fixed[off:off + n] = False
        fixed[max(lay['data'][0] - 4, 0):lay['data'][0]] = False
    for f in FIELDS[msgtype]:
        off, n = lay[f]
        fixed[off:off + 8 * n] = False
    return fixed


_PREFIX = np.frombuffer(b'sigma@', np.uint8)


def _label_stamps(rows: np.ndarray, lay: dict) -> np.ndarray:
    """Per row: the stamp (ns) in a first dimension label ``sigma@<ns>`` (the state a σ
    answers, :func:`~soft_arm_sim.io.topics.sigma_label`), −1 where the label is another."""
    if not lay['labels'] or lay['labels'][0][1] <= len(_PREFIX):
        return -np.ones(len(rows), np.int64)
    off, n = lay['labels'][0]
    lab = rows[:, off:off + n]
    digits = lab[:, len(_PREFIX):].astype(np.int64) - ord('0')
    ok = (lab[:, :len(_PREFIX)] == _PREFIX).all(axis=1) & ((digits >= 0) & (digits <= 9)).all(axis=1)
    ok &= digits.shape[1] <= 18
    value = digits @ (10 ** np.arange(digits.shape[1] - 1, -1, -1, dtype=np.int64))
    return np.where(ok, value, -1)


def decode_groups(raws: list, msgtype: str) -> list[dict]:
    """Bulk decode messages of one type that may differ in structure (frame, names,
    lengths): one dict per structure with ``idx`` (positions in ``raws``), ``layout``
    (None: the messages do not parse) and, parsed, ``stamp_ns`` (stamped types; for
    Float64MultiArray ``label_stamp_ns``, see :func:`_label_stamps`) and one float64 array
    (len(idx) × count) per numeric field of :data:`FIELDS`.

    Messages are grouped by length (and, for Float64MultiArray, the first label's length,
    which shifts the alignment); within a group those sharing every non-numeric byte with
    the group's first message are decoded at once with numpy, the others form further
    groups (a foreign frame of the same length, a renamed joint)."""
    fields = FIELDS[msgtype]
    stamped = msgtype != 'std_msgs/msg/Float64MultiArray'
    lengths = np.fromiter(map(len, raws), dtype=np.int64, count=len(raws))
    keys = lengths
    if not stamped:      # σ labels vary in length: the same size may align differently
        keys = lengths << 32 | np.fromiter((int.from_bytes(r[8:12], 'little') if len(r) >= 12
                                            else 0 for r in raws), np.int64, len(raws))
    out: list[dict] = []
    for key in np.unique(keys):
        idx = np.flatnonzero(keys == key)
        L = int(lengths[idx[0]])
        buf = b''.join(raws) if len(idx) == len(raws) else b''.join(raws[i] for i in idx)
        rows = np.frombuffer(buf, np.uint8).reshape(len(idx), L)
        todo = np.arange(len(idx))
        while len(todo):
            first = rows[todo[0]].tobytes()
            lay = _layout(first, msgtype)
            if lay is None:                  # unparseable: the whole rest of this length
                out.append({'idx': idx[todo], 'layout': None})
                break
            fixed = _variable_mask(lay, msgtype, L)
            same = (rows[todo][:, fixed] == rows[todo[0], fixed]).all(axis=1)
            sel, todo = todo[same], todo[~same]
            part = rows[sel]
            grp = {'idx': idx[sel], 'layout': lay}
            if stamped:
                sec = part[:, 4:8].copy().view('<i4')[:, 0].astype(np.int64)
                nsec = part[:, 8:12].copy().view('<u4')[:, 0].astype(np.int64)
                grp['stamp_ns'] = sec * 10**9 + nsec
            else:
                grp['label_stamp_ns'] = _label_stamps(part, lay)
            for f in fields:
                off, n = lay[f]
                grp[f] = part[:, off:off + 8 * n].copy().view('<f8')
            out.append(grp)
    return out


def decode_many(raws: list, msgtype: str) -> dict:
    """Bulk decode messages of one type and one structure: ``stamp_ns`` (int64;
    Float64MultiArray: none) and one float64 array (len × count) per numeric field, in
    the order of ``raws``; ValueError if they differ in structure (see
    :func:`decode_groups` for mixed traffic)."""
    groups = decode_groups(raws, msgtype)
    out: dict = {'layout': groups[0]['layout'] if groups else None}
    for g in groups:
        lay = g['layout']
        if lay is None:
            raise ValueError(f'{msgtype}: {len(g["idx"])} messages do not parse')
        if lay.get('names', []) != out['layout'].get('names', []):
            raise ValueError(f'{msgtype}: messages with different joint names in one bag')
        stamped = msgtype != 'std_msgs/msg/Float64MultiArray'
        if (stamped and len(groups) > 1) or \
                any(lay[f][1] != out['layout'][f][1] for f in FIELDS[msgtype]):
            raise ValueError(f'{msgtype}: messages of {lay["size"]} bytes with different '
                             'structure')
        if 'stamp_ns' in g:
            out.setdefault('stamp_ns', np.zeros(len(raws), np.int64))[g['idx']] = g['stamp_ns']
        for f in FIELDS[msgtype]:
            out.setdefault(f, np.zeros((len(raws), lay[f][1])))[g['idx']] = g[f]
    return out


def multiarray_rows(raws: list, width: int) -> np.ndarray:
    """The rows of Float64MultiArray messages that each hold r × ``width`` values (r may
    differ between messages: the batches of ``controller/tick``), in message order."""
    lengths = np.fromiter(map(len, raws), dtype=np.int64, count=len(raws))
    parts: list = [None] * len(raws)
    for L in np.unique(lengths):
        idx = np.flatnonzero(lengths == L)
        dec = decode_many([raws[i] for i in idx], 'std_msgs/msg/Float64MultiArray')
        data, dims = dec['data'], dec['layout']['dims']
        if data.shape[1] % width or (len(dims) == 2 and dims[1][1] != width):
            raise ValueError(f'Float64MultiArray of {data.shape[1]} values is not rows of '
                             f'{width}')
        for j, i in enumerate(idx):
            parts[i] = data[j].reshape(-1, width)
    return np.concatenate(parts) if parts else np.zeros((0, width))


def fill_template(template, stamp_ns: np.ndarray | None, fields: dict) -> list[bytes]:
    """Copies of a template message (``(uint8 array, layout)``) with the stamps (ns) and the
    float64 blocks of ``fields`` (name → len × ≤count array) replaced: bulk encoding."""
    raw, lay = template
    rows = np.tile(raw, (len(next(iter(fields.values()))), 1))
    if stamp_ns is not None:
        rows[:, 4:8] = (stamp_ns // 10**9).astype('<i4').view(np.uint8).reshape(-1, 4)
        rows[:, 8:12] = (stamp_ns % 10**9).astype('<u4').view(np.uint8).reshape(-1, 4)
    for name, vals in fields.items():
        off, n = lay[name]
        block = np.zeros((len(rows), n))
        block[:, :vals.shape[1]] = vals
        rows[:, off:off + 8 * n] = np.ascontiguousarray(block, '<f8').view(np.uint8)
    return [r.tobytes() for r in rows]


def _cdr_string(out: bytearray, text: str) -> None:
    """Append a CDR string (u32 length with the NUL, characters, NUL) at 4-alignment."""
    out.extend(b'\0' * (-(len(out) - 4) % 4))
    data = text.encode() + b'\0'
    out.extend(struct.pack('<I', len(data)) + data)


class JointStateEncoder:
    """Serialized JointStates of one layout (joint names, frame, the lengths of position,
    velocity and effort: n each unless ``counts`` says otherwise): encoded once, then
    :meth:`encode` writes the stamp and the float64 blocks in place — what rclpy would
    serialize, without building a message per state (the simulator publishes these bytes,
    the controller its σ: ``counts`` (0, 0, k); ``test_analyze`` and ``test_control_nodes``
    check them against rclpy)."""

    def __init__(self, names: list[str], frame_id: str, counts: tuple | None = None):
        n = len(names)
        out = bytearray(b'\0\1\0\0' + bytes(8))            # CDR little endian, stamp
        _cdr_string(out, frame_id)
        out.extend(b'\0' * (-(len(out) - 4) % 4) + struct.pack('<I', n))
        for name in names:
            _cdr_string(out, name)
        self.blocks = []
        for c in counts or (n, n, n):                          # position, velocity, effort
            out.extend(b'\0' * (-(len(out) - 4) % 4) + struct.pack('<I', c))
            if c:
                out.extend(b'\0' * (-(len(out) - 4) % 8))
            self.blocks.append((len(out), 8 * c))
            out.extend(bytes(8 * c))
        self.n, self.buf = n, out

    def encode(self, sec: int, nanosec: int, position, velocity, effort) -> bytes:
        """The message's bytes (float64 vectors of the layout's lengths; stamp sec /
        nanosec)."""
        buf = self.buf
        struct.pack_into('<iI', buf, 4, sec, nanosec)
        for (off, size), vec in zip(self.blocks, (position, velocity, effort)):
            if size:
                buf[off:off + size] = np.ascontiguousarray(vec, '<f8').tobytes()
        return bytes(buf)
