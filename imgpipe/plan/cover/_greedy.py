"""Greedy set cover, its pruning and the budget's swap search: the selection steps every start goes through."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def greedy_cover(cov: sp.csr_matrix, target: np.ndarray, need: int | None = None, max_views: int | None = None) -> list[int]:
    """Greedy set cover of the ``target`` samples (bool mask), then redundant views dropped.

    ``need``: stop once this many target samples are covered (default: all coverable).
    Returns the chosen rows of ``cov`` in the order chosen.
    """
    c = cov[:, np.flatnonzero(target)].tocsr()
    c.sum_duplicates()
    # Only rows with a target sample can be chosen: argmax over them picks the same first maximum.
    live = np.flatnonzero(np.diff(c.indptr) > 0)
    c = c[live]
    ct = c.T.tocsr()
    tind, tptr = ct.indices, ct.indptr
    gain = np.diff(c.indptr).astype(np.int64)
    covered = np.zeros(c.shape[1], bool)
    n_covered = 0
    chosen: list[int] = []
    while True:
        if need is not None and n_covered >= need:
            break
        if max_views is not None and len(chosen) >= max_views:
            break
        if not len(gain):
            break
        j = int(np.argmax(gain))
        if gain[j] <= 0:
            break
        cols = c.indices[c.indptr[j] : c.indptr[j + 1]]
        new = cols[~covered[cols]]
        covered[new] = True
        n_covered += len(new)
        chosen.append(j)
        if len(new):
            # The rows covering the new samples lose one each (a row repeats once per new sample it covers).
            np.subtract.at(gain, np.concatenate([tind[tptr[s] : tptr[s + 1]] for s in new.tolist()]), 1)
    # Drop views whose samples all have another chosen view, smallest first.
    count = np.bincount(c[chosen].indices, minlength=c.shape[1]).astype(np.int64) if chosen else np.zeros(c.shape[1], np.int64)
    sizes = {j: c.indptr[j + 1] - c.indptr[j] for j in chosen}
    drop = set()
    for j in sorted(chosen, key=lambda j: (sizes[j], j)):
        cols = c.indices[c.indptr[j] : c.indptr[j + 1]]
        if (count[cols] >= 2).all():
            count[cols] -= 1
            drop.add(j)
    return [int(live[j]) for j in chosen if j not in drop]


def swap_improve(pool: sp.csr_matrix, rows: list[int], target: np.ndarray, max_iter: int = 200) -> list[int]:
    """Local search for a fixed view count: swap the view with the fewest unique samples
    for the candidate that adds the most, while that covers more (max-coverage)."""
    c = pool[:, np.flatnonzero(target)].tocsr()
    sel = list(rows)
    count = np.asarray(c[sel].sum(axis=0)).ravel().astype(np.int64) if sel else np.zeros(c.shape[1], np.int64)
    for _ in range(max_iter):
        if not sel:
            break
        uniq = np.array([int((count[c.indices[c.indptr[j] : c.indptr[j + 1]]] == 1).sum()) for j in sel])
        swapped = False
        for w in np.argsort(uniq, kind="stable"):
            j_out = sel[w]
            cols = c.indices[c.indptr[j_out] : c.indptr[j_out + 1]]
            count[cols] -= 1
            gain = c @ (count == 0).astype(np.int64)
            gain[sel] = -1
            j_in = int(np.argmax(gain))
            if gain[j_in] > uniq[w]:
                sel[w] = j_in
                count[c.indices[c.indptr[j_in] : c.indptr[j_in + 1]]] += 1
                swapped = True
                break
            count[cols] += 1
        if not swapped:
            break
    return sel


def _prune(cov: sp.csr_matrix, rows: list[int], target: np.ndarray, need: int) -> list[int]:
    """Drop chosen rows, smallest first, while coverage of ``target`` stays >= need."""
    c = cov[rows][:, np.flatnonzero(target)].tocsr()
    count = np.asarray(c.sum(axis=0)).ravel().astype(np.int64)
    covered = int((count > 0).sum())
    sizes = np.diff(c.indptr)
    # Counts only fall as rows are dropped, so a row's loss only grows: rows that would lose
    # more than the initial slack can never be dropped, and need no visit.
    lost0 = np.bincount(np.repeat(np.arange(len(rows)), sizes), count[c.indices] == 1, minlength=len(rows))
    slack = covered - need
    drop = set()
    for i in np.lexsort((np.arange(len(rows)), sizes)):
        if lost0[i] > slack:
            continue
        cols = c.indices[c.indptr[i] : c.indptr[i + 1]]
        lost = int((count[cols] == 1).sum())
        if covered - lost >= need:
            count[cols] -= 1
            covered -= lost
            drop.add(i)
    return [r for i, r in enumerate(rows) if i not in drop]


def _prune2(c: sp.csr_matrix, n1: int, need1: int, need2: int) -> np.ndarray:
    """Rows kept after dropping rows, smallest first, while columns [:n1] keep need1 covered and [n1:] need2."""
    c = c.tocsr()
    count = np.asarray(c.sum(axis=0)).ravel().astype(np.int64)
    cov1, cov2 = int((count[:n1] > 0).sum()), int((count[n1:] > 0).sum())
    sizes = np.diff(c.indptr)
    # Counts only fall as rows are dropped, so a row's losses only grow and the slack only shrinks:
    # a row that loses more than the initial slack in either set is never dropped (no visit needed).
    row = np.repeat(np.arange(c.shape[0]), sizes)
    once = count[c.indices] == 1
    l1_0 = np.bincount(row, once & (c.indices < n1), minlength=c.shape[0])
    l2_0 = np.bincount(row, once & (c.indices >= n1), minlength=c.shape[0])
    never = (l1_0 > cov1 - need1) | (l2_0 > cov2 - need2)
    drop = np.zeros(c.shape[0], bool)
    for i in np.lexsort((np.arange(c.shape[0]), sizes)):
        if never[i]:
            continue
        cc = c.indices[c.indptr[i] : c.indptr[i + 1]]
        lost = cc[count[cc] == 1]
        l1 = int((lost < n1).sum())
        l2 = len(lost) - l1
        if cov1 - l1 >= need1 and cov2 - l2 >= need2:
            count[cc] -= 1
            cov1, cov2 = cov1 - l1, cov2 - l2
            drop[i] = True
    return np.flatnonzero(~drop)
