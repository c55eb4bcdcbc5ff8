"""``controller/tick`` rows in a bag: their width and the σ each row answered with.

A row is :data:`~soft_arm_sim.io.topics.TICK_FIELDS`, the target used (m values), then σ
(k values); bags of older versions have rows without σ, and one row per message.
"""
from __future__ import annotations

import warnings
from collections import deque

import numpy as np

from soft_arm_sim.io import topics as T

from soft_arm_sim.io.cdr import decode_many, multiarray_layout


def tick_width(raws: list, m: int) -> int:
    """Values per controller/tick row: the ``field`` dim of a batched message, else the
    fields and the target (rows of older bags carry no σ)."""
    dims = multiarray_layout(raws[0])['dims']
    return dims[1][1] if len(dims) == 2 else len(T.TICK_FIELDS) + m


def sigma_of_rows(tick: np.ndarray, w0: int, sig: dict | None, path=''):
    """(σ per tick row, log time of that σ's ``sigma`` message per row, −1: not recorded).

    Rows that carry σ (columns w0…) are matched to the recorded ``sigma`` messages by
    their exact values, in order, so a lost or unrecorded message shifts nothing; older
    rows without σ are paired with the messages by order."""
    if tick.shape[1] > w0:
        rows, log = tick[:, w0:], -np.ones(len(tick), np.int64)
        if sig:
            pool: dict = {}
            for j, row in enumerate(decode_many(sig['raw'], T.TYPES[T.SIGMA])['data']):
                pool.setdefault(row.tobytes(), deque()).append(j)
            for i, row in enumerate(rows):
                queue = pool.get(row.tobytes())
                if queue:
                    log[i] = sig['log_ns'][queue.popleft()]
        return rows, log
    values = decode_many(sig['raw'], T.TYPES[T.SIGMA])['data']
    n = min(len(values), len(tick))
    if len(values) != len(tick):
        warnings.warn(f'{path}: {len(values)} sigma but {len(tick)} controller/tick rows; '
                      f'pairing the first {n}', stacklevel=3)
    return values[:n], sig['log_ns'][:n]
