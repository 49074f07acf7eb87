"""A fixed-size ring buffer of logged rows: the lab's memory stays bounded over hours."""

from __future__ import annotations

import numpy as np


class RingBuffer:
    """The last ``capacity`` rows of a ``ncols``-column float log, oldest overwritten first.

    Args:
        capacity: Rows kept [steps]; at 1 kHz, 30 000 rows are the last 30 s.
        ncols: Columns per row.
        side: a column also kept contiguous, for ``window`` to read whole: read from the
            rows it strides over the whole ring's memory (a cache line per value), and the
            lab reads the QP-time column whole 24 times a second per session.
    """

    def __init__(self, capacity: int, ncols: int, side: int | None = None) -> None:
        if capacity < 1:
            raise ValueError("capacity must be at least 1")
        self.capacity = int(capacity)
        self._data = np.zeros((self.capacity, ncols))
        self._side_col = side
        self._side = np.zeros(self.capacity) if side is not None else None
        self._head = 0  # next row to write
        self._size = 0

    def __len__(self) -> int:
        return self._size

    @property
    def nbytes(self) -> int:
        """Memory held by the rows [B]; constant whatever was appended."""
        return self._data.nbytes + (0 if self._side is None else self._side.nbytes)

    def clear(self) -> None:
        """Forget every row (the memory is kept)."""
        self._head = 0
        self._size = 0

    def extend(self, rows: np.ndarray) -> None:
        """Append ``rows`` (shape (n, ncols)); only the newest ``capacity`` rows are kept."""
        n = len(rows)
        if n == 0:
            return
        cap = self.capacity
        if n >= cap:
            self._data[:] = rows[-cap:]
            if self._side is not None:
                self._side[:] = rows[-cap:, self._side_col]
            self._head = 0
            self._size = cap
            return
        end = self._head + n
        if end <= cap:
            self._data[self._head : end] = rows
            if self._side is not None:
                self._side[self._head : end] = rows[:, self._side_col]
        else:
            first = cap - self._head
            self._data[self._head :] = rows[:first]
            self._data[: n - first] = rows[first:]
            if self._side is not None:
                self._side[self._head :] = rows[:first, self._side_col]
                self._side[: n - first] = rows[first:, self._side_col]
        self._head = end % cap
        self._size = min(cap, self._size + n)

    def last(self, n: int | None = None) -> np.ndarray:
        """A copy of the newest ``n`` rows (all if None), oldest first."""
        n = self._size if n is None else max(0, min(int(n), self._size))
        start = (self._head - n) % self.capacity
        if start + n <= self.capacity:
            return self._data[start : start + n].copy()
        return np.concatenate([self._data[start:], self._data[: self._head]])

    def newest(self) -> np.ndarray | None:
        """The newest row (a view), or None when empty."""
        if self._size == 0:
            return None
        return self._data[(self._head - 1) % self.capacity]

    def window(self, n: int, stride: int, col: int, skip: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """``n`` rows (n a multiple of ``stride``) ending ``skip`` rows before the newest: every
        ``stride``-th row (the last of each group), and the full column ``col``; copies, oldest first."""
        skip = max(0, min(int(skip), self._size))
        n = max(0, min(int(n), self._size - skip))
        end = (self._head - skip) % self.capacity
        start = (end - n) % self.capacity
        column = self._side if col == self._side_col and self._side is not None else self._data[:, col]
        if start + n <= self.capacity:  # contiguous: slices, no index arrays
            block = self._data[start : start + n]
            return block[stride - 1 :: stride].copy(), column[start : start + n].copy()
        idx = (end - n + np.arange(n)) % self.capacity
        return self._data[idx[stride - 1 :: stride]], column[idx]

    def indices(self, n: int) -> np.ndarray:
        """Row indices of the newest ``n`` rows, oldest first (for ``take``)."""
        n = max(0, min(int(n), self._size))
        return (self._head - n + np.arange(n)) % self.capacity

    def take(self, idx: np.ndarray, col: int | None = None) -> np.ndarray:
        """Copy of the rows ``idx`` (all columns, or only ``col``)."""
        return self._data[idx] if col is None else self._data[idx, col]
