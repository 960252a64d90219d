"""Per-run random streams: ``B`` independent generators drawn from in one call.

Every run of a batch (a row of a native vector env, a filter of a batched
estimator) owns its own random stream, seeded from its own seed, so that the
numbers run ``i`` sees do not depend on which other runs share its batch or its
worker: row ``i`` of a batch seeded with ``s`` sees the same draws as a single
run seeded with ``s + i`` (Gymnasium's ``SyncVectorEnv`` convention).

:class:`RowStreams` holds, per row, a buffer of standard normals and a buffer
of uniforms on ``[0, 1)``, refilled in blocks from that row's generators. A
request ``normal(n, rows)`` takes the next ``n`` numbers of every selected row
in one vectorised gather; only the refills loop over rows, once per block.
Because NumPy's ``Generator.standard_normal`` and ``Generator.random`` produce
the same sequence whatever the sizes of the calls (``g.standard_normal(3)``
then ``g.standard_normal(5)`` equals ``g.standard_normal(8)``), the numbers a
row receives are exactly those of its generator, independent of the block
size and of how the requests were grouped.

Seeding: a row seeded with ``s`` uses the two children of
``numpy.random.default_rng(s)`` (``Generator.spawn(2)``: normals, uniforms), so
the generator ``default_rng(s)`` itself stays free for other draws of that run
(e.g. an environment's hidden-parameter draws from its ``np_random``).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["RowStreams", "row_seeds", "child_generators"]


def row_seeds(seed, batch: int, what: str = "seed") -> list[int | None]:
    """Per-row seeds: ``None`` -> ``[None] * batch`` (fresh entropy per row), an int ``s`` ->
    ``[s, s + 1, ..., s + batch - 1]``, a sequence of ``batch`` ints or ``None`` -> itself (as
    ``gymnasium.vector.SyncVectorEnv.reset`` takes them).

    Raises ``ValueError`` naming ``what`` for a negative seed, a non-integer or a sequence of the wrong length.
    """
    if seed is None:
        return [None] * batch
    if isinstance(seed, (bool, np.bool_, str, bytes, float)):
        raise ValueError(f"{what} must be a non-negative integer or a sequence of {batch} of them, got {seed!r}")
    if isinstance(seed, (int, np.integer)):
        s = int(seed)
        if s < 0:
            raise ValueError(f"{what} must be a non-negative integer, got {seed!r}")
        return [s + i for i in range(batch)]
    try:
        seeds = list(seed)
    except TypeError:
        raise ValueError(f"{what} must be a non-negative integer or a sequence of {batch} of them, "
                         f"got {seed!r}") from None
    if len(seeds) != batch:
        raise ValueError(f"{what} must have one seed per run ({batch}), got {len(seeds)}")
    out: list[int | None] = []
    for s in seeds:
        if s is None:
            out.append(None)
            continue
        if isinstance(s, (bool, np.bool_)) or not isinstance(s, (int, np.integer)) or int(s) < 0:
            raise ValueError(f"{what} must hold non-negative integers (or None), got {s!r}")
        out.append(int(s))
    return out


def child_generators(gen: np.random.Generator) -> tuple[np.random.Generator, np.random.Generator]:
    """The two child generators ``(normals, uniforms)`` of ``gen`` (from its seed sequence, not its state)."""
    a, b = gen.spawn(2)
    return a, b


class RowStreams:
    """``B`` per-row streams of standard normals and uniforms (see the module docstring).

    Args:
        generators: one ``numpy.random.Generator`` per row; the row's streams are its two children
            (:func:`child_generators`).
        block: minimum refill size (numbers) of a row's buffer.
    """

    def __init__(self, generators: Sequence[np.random.Generator], block: int = 1024) -> None:
        gens = list(generators)
        if not gens:
            raise ValueError("RowStreams needs at least one generator")
        self.B = len(gens)
        self.block = int(block)
        self._norm_gen: list[np.random.Generator] = [None] * self.B  # type: ignore[list-item]
        self._unif_gen: list[np.random.Generator] = [None] * self.B  # type: ignore[list-item]
        # per stream: buffer (B, W), read pointer (B,), end of the valid numbers (B,)
        self._state = {"standard_normal": [np.zeros((self.B, 0)), np.zeros(self.B, np.int64), np.zeros(self.B, np.int64)],
                       "random": [np.zeros((self.B, 0)), np.zeros(self.B, np.int64), np.zeros(self.B, np.int64)]}
        self.reseed(np.ones(self.B, dtype=bool), gens)

    @classmethod
    def from_seeds(cls, seed, batch: int, block: int = 1024, what: str = "seed") -> "RowStreams":
        """Rows seeded by :func:`row_seeds` (``seed + i`` for row ``i`` when ``seed`` is an int)."""
        return cls([np.random.default_rng(s) for s in row_seeds(seed, batch, what)], block)

    def reseed(self, rows: np.ndarray, generators: Sequence[np.random.Generator]) -> None:
        """Give the rows ``rows`` (bool ``(B,)``) fresh streams from ``generators`` (one per selected row)."""
        idx = np.flatnonzero(rows)
        gens = list(generators)
        if len(gens) != idx.size:
            raise ValueError(f"reseed needs one generator per selected row ({idx.size}), got {len(gens)}")
        for i, g in zip(idx, gens):
            self._norm_gen[i], self._unif_gen[i] = child_generators(g)
        for _, ptr, end in self._state.values():   # empty those rows: the next request refills them
            ptr[idx] = 0
            end[idx] = 0

    # ------------------------------------------------------------------ draws
    def normal(self, n: int, rows: np.ndarray | None = None) -> np.ndarray:
        """The next ``n`` standard normals of each row: ``(B, n)``; rows not in ``rows`` (bool mask) get 0
        and do not advance."""
        return self._take(n, rows, "standard_normal", self._norm_gen)

    def uniform(self, n: int, rows: np.ndarray | None = None) -> np.ndarray:
        """The next ``n`` uniforms on ``[0, 1)`` of each row: ``(B, n)``; unselected rows get 0."""
        return self._take(n, rows, "random", self._unif_gen)

    def _take(self, n: int, rows, method: str, gens) -> np.ndarray:
        n = int(n)
        if n < 0:
            raise ValueError(f"cannot draw a negative number of values, got {n}")
        idx = None                                       # all rows
        if rows is not None:
            sel = np.asarray(rows, dtype=bool)
            if sel.shape != (self.B,):
                raise ValueError(f"rows must be a bool mask of shape ({self.B},), got shape {sel.shape}")
            if not sel.all():
                idx = np.flatnonzero(sel)
                if n == 0 or idx.size == 0:
                    return np.zeros((self.B, n))
        st = self._state[method]
        buf, ptr, end = st
        if idx is None and self.B == 1:                  # one row with enough buffered: the slice, on ints
            p0 = int(ptr[0])
            if p0 + n <= int(end[0]):
                ptr[0] = p0 + n
                return buf[:, p0:p0 + n].copy()
        if idx is None:
            over = ptr + n > end
            short = np.flatnonzero(over) if over.any() else None
        else:
            short = idx[ptr[idx] + n > end[idx]]
        if short is not None and short.size:
            width = max(buf.shape[1], self.block, 4 * n)
            if width > buf.shape[1]:
                grown = np.full((self.B, width), np.nan)
                grown[:, :buf.shape[1]] = buf
                buf = st[0] = grown
            # once per block and row: keep the unread numbers, then refill the rest of the row in place
            for i, p, k in zip(short.tolist(), ptr[short].tolist(), (end[short] - ptr[short]).tolist()):
                row = buf[i]
                if k:
                    row[:k] = row[p:p + k]
                getattr(gens[i], method)(out=row[k:])
            ptr[short] = 0
            end[short] = width
        flat, width = buf.reshape(-1), buf.shape[1]
        if idx is None:
            p0 = ptr[0]
            if p0 + n <= width and (ptr == p0).all():    # rows in lockstep (the common case): one slice
                out = buf[:, p0:p0 + n].copy()
            else:
                out = flat[(np.arange(self.B) * width + ptr)[:, None] + np.arange(n)]
            ptr += n
            return out
        out = np.zeros((self.B, n))
        out[idx] = flat[(idx * width + ptr[idx])[:, None] + np.arange(n)]
        ptr[idx] += n
        return out
