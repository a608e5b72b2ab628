"""Memo of eval-mode next states of all-categorical rows, kept across roll-out calls.

A CEM plan asks the model for roll-outs of overlapping candidate sets: the five iterations
of one plan share start states and, as the sampling distribution narrows, most action
prefixes. Eval-mode predictions are row-wise and deterministic (the same contract the
in-call row deduplication relies on), so the most likely next state of a (state, action)
row seen before under the same weights is known. :class:`RolloutMemo` keeps those rows,
keyed by the integer row key of :class:`fcdl_model.base.RowKeys`, until the weights change
(:func:`fcdl_model.table_cache.weights_key`) or it holds ``capacity`` rows (then it starts
empty again, so memory stays bounded).
"""

from __future__ import annotations

import torch
from torch import Tensor

#: Rows one memo holds before it starts over.
DEFAULT_CAPACITY = 8192


class RolloutMemo:
    """Next state per row key, valid for one weights key."""

    def __init__(self, capacity: int = DEFAULT_CAPACITY) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.weights: tuple | None = None
        self._slots: dict[int, int] = {}
        self._values: Tensor | None = None  # [allocated rows, Ds]
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._slots)

    def clear(self) -> None:
        """Forget every row (the storage is kept for reuse)."""
        self._slots.clear()

    def sync(self, weights_key: tuple) -> None:
        """Start empty when the weights (or whatever else the key covers: the caller adds
        the inputs' dtype and device) differ from those the rows were computed with."""
        if weights_key != self.weights:
            self.clear()
            self.weights = weights_key

    def lookup(self, keys: Tensor) -> tuple[list[int], list[int]]:
        """Slots of distinct ``keys`` (-1 when unknown) and the positions of the unknown
        ones. Makes room first when the unknown ones might not fit."""
        if len(self._slots) + keys.numel() > self.capacity:
            self.clear()
        get = self._slots.get
        slots = [get(k, -1) for k in keys.tolist()]
        miss = [i for i, s in enumerate(slots) if s < 0]
        self.hits += len(slots) - len(miss)
        self.misses += len(miss)
        return slots, miss

    def store(self, keys: Tensor, values: Tensor) -> list[int]:
        """Remember ``values [n, Ds]`` for distinct, unknown ``keys [n]``; their slots."""
        start = len(self._slots)
        end = start + values.shape[0]
        if end > self.capacity:
            raise ValueError(f"memo overflow: {end} rows exceed the capacity {self.capacity}")
        vals = self._values
        kind = (values.shape[1:], values.dtype, values.device)
        if vals is None or (vals.shape[1:], vals.dtype, vals.device) != kind:
            if start:
                raise ValueError("memo rows of another shape, dtype or device: sync first")
            vals = values.new_empty((max(256, end), *values.shape[1:]))
        elif end > vals.shape[0]:
            grown = vals.new_empty((min(self.capacity, max(end, 2 * vals.shape[0])),
                                    *vals.shape[1:]))  # fmt: skip
            grown[:start] = vals[:start]
            vals = grown
        vals[start:end] = values
        self._values = vals
        slots = list(range(start, end))
        self._slots.update(zip(keys.tolist(), slots))
        return slots

    def values(self, slots: Tensor) -> Tensor:
        """Stored rows at ``slots`` (a long tensor of known slots)."""
        assert self._values is not None
        return self._values.index_select(0, slots)


def first_rows(inverse: Tensor, count: int) -> Tensor:
    """Index of the first row of each of ``count`` groups given the group of every row."""
    B = inverse.shape[0]
    first = torch.full((count,), B, dtype=torch.long, device=inverse.device)
    return first.scatter_reduce_(0, inverse, torch.arange(B, device=inverse.device), "amin")
