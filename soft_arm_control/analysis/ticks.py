"""``controller/tick`` rows in a bag: the σ message each row answered with.

A row is :data:`~soft_arm_sim.io.topics.TICK_FIELDS`, the target used (m values), then σ
(k values); the analysis keeps stamp_s, cond, clamped and σ (:mod:`.bag_read`).
"""
from __future__ import annotations

import numpy as np


def _occurrence(keys: np.ndarray) -> np.ndarray:
    """Per element: how many equal elements come before it (0 for the first)."""
    order = np.argsort(keys, kind='stable')
    sk = keys[order]
    start = np.r_[0, np.flatnonzero(sk[1:] != sk[:-1]) + 1] if len(sk) else np.zeros(0, int)
    group_start = np.repeat(start, np.diff(np.r_[start, len(sk)]))
    occ = np.empty(len(keys), np.int64)
    occ[order] = np.arange(len(keys)) - group_start
    return occ


def match_in_order(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per row of ``a``: the index of a row of ``b`` with the same bytes, the j-th of equal
    rows of ``a`` paired with the j-th of equal rows of ``b`` (−1 where ``b`` has none
    left), vectorised (sorts, no Python object per row)."""
    if not len(a) or not len(b):
        return -np.ones(len(a), np.int64)
    row = np.dtype((np.void, a.dtype.itemsize * a.shape[1]))
    va = np.ascontiguousarray(a).view(row)[:, 0]
    vb = np.ascontiguousarray(b, dtype=a.dtype).view(row)[:, 0]
    _, inv = np.unique(np.concatenate([va, vb]), return_inverse=True)
    inv = inv.ravel().astype(np.int64)
    ia, ib = inv[:len(va)], inv[len(va):]
    oa, ob = _occurrence(ia), _occurrence(ib)
    big = int(max(oa.max(), ob.max())) + 1
    ka, kb = ia * big + oa, ib * big + ob
    order = np.argsort(kb, kind='stable')
    pos = np.minimum(np.searchsorted(kb[order], ka), len(kb) - 1)
    return np.where(kb[order][pos] == ka, order[pos], -1)


def sigma_log_of_rows(rows_sigma: np.ndarray, sig: dict | None,
                      row_stamps: np.ndarray | None = None) -> np.ndarray:
    """Per tick row: the log time of the recorded ``sigma`` message carrying its σ (ns),
    −1 where none is in the bag. σ that carry the stamp of the state they answer (the
    JointState's header; in old bags the label ``sigma@<ns>``) are matched by it
    (``row_stamps``, ns), others (old bags: unlabelled, ``stamp_ns`` −1) by their exact
    values, in order; either way a lost or unrecorded message shifts nothing."""
    if not sig or not len(sig['log_ns']):
        return -np.ones(len(rows_sigma), np.int64)
    labels = sig.get('stamp_ns')
    if row_stamps is not None and labels is not None and (labels >= 0).all():
        order = np.argsort(labels, kind='stable')          # the first σ of each stamp
        pos = np.minimum(np.searchsorted(labels[order], row_stamps), len(labels) - 1)
        j = np.where(labels[order][pos] == row_stamps, order[pos], -1)
    else:
        j = match_in_order(rows_sigma, sig['data'])
    return np.where(j >= 0, sig['log_ns'][np.maximum(j, 0)], -1)
