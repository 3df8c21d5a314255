"""Exact text for float32 tables: :func:`encode_rows`, shared by every text format we write.

Each cell is written with ten fixed decimals (as Epic writes Live Link Face) when that text
parses back to the identical float32, else as ``%.9g`` (nine significant digits always do).
The work is vectorised with numpy (digit lookup tables, no Python loop per cell).

Offers :func:`encode_rows` and :func:`encode_cells`; raises nothing for finite input.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

_FIXED_LIMIT = 1e5  # |x| below this: fixed decimals stay exact in int64 and float64


def _digit_tables() -> tuple[np.ndarray, np.ndarray]:
    """ASCII of 0..99999: five zero-padded digits, and the same with leading zeros as 0 bytes."""
    k = np.arange(100000)
    full = np.stack([48 + (k // 10**p) % 10 for p in (4, 3, 2, 1, 0)], axis=1).astype(np.uint8)
    lead = full.copy()
    for j, p in enumerate((4, 3, 2, 1)):
        lead[k < 10**p, j] = 0
    return full, lead


_FULL5, _LEAD5 = _digit_tables()


def _fixed_cells(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ten-decimal text of float32 cells as ``[..., 17]`` bytes (0 = nothing), and a mask of
    the cells where that text reads back as exactly the same float32."""
    with np.errstate(all="ignore"):
        x64 = np.where(np.abs(x) < _FIXED_LIMIT, x.astype(np.float64), 0.0)
        y = x64 * 1e10
        r = np.rint(y)
        # y carries one rounding (relative 2^-53); a cell that close to a .5 tie may round
        # differently from exact decimal formatting, so it goes to the exact %.9g path.
        near_tie = np.abs(np.abs(y - np.floor(y)) - 0.5) <= np.abs(y) * 2.0**-51
        ok = (np.abs(x) < _FIXED_LIMIT) & ~near_tie & ((r / 1e10).astype(np.float32) == x)
    a = np.where(ok, np.abs(r), 0.0).astype(np.int64)
    ip, fp = np.divmod(a, 10**10)
    hi, lo = np.divmod(fp, 10**5)
    out = np.empty(x.shape + (17,), dtype=np.uint8)
    out[..., 0] = np.where(np.signbit(x), ord("-"), 0)
    out[..., 1:6] = np.take(_LEAD5, ip, axis=0)  # np.take: faster than fancy indexing here
    out[..., 6] = ord(".")
    out[..., 7:12] = np.take(_FULL5, hi, axis=0)
    out[..., 12:17] = np.take(_FULL5, lo, axis=0)
    out[~ok] = 0
    return out, ok


def _exact_text(v: float) -> str:
    """One cell the vectorised path left out (a near-tie, or too large): ten decimals when
    Python's correctly rounded text of them reads back as the same float32, else ``%.9g``."""
    fixed = "%.10f" % v
    if abs(v) < _FIXED_LIMIT and np.float32(float(fixed)) == np.float32(v):
        return fixed
    return "%.9g" % v


def _as_bytes(strings: Sequence[str], width: int | None = None) -> np.ndarray:
    """ASCII strings as a zero-padded ``[n, width]`` uint8 matrix."""
    arr = np.array([s.encode("ascii") for s in strings], dtype=f"S{width}" if width else None)
    w = arr.dtype.itemsize
    return arr.view(np.uint8).reshape(len(strings), w)


def encode_rows(
    values: np.ndarray,
    prefix: Sequence[str] | None = None,
    *,
    sep: str = ",",
    row_start: str = "",
    row_end: str = "\n",
    chunk: int = 16384,
) -> bytes:
    """Delimited text for float32 ``values[rows, cols]``, exact on reading back as float32.

    Each cell is written with ten fixed decimals (as Epic writes Live Link Face) when
    that text parses back to the identical float32, else as ``%.9g`` (nine significant digits
    always do). ``prefix[i]`` (ASCII), when given, starts row ``i`` followed by ``sep``.
    Vectorised with numpy: 100k rows of 61 columns take a second or two.
    """
    values = np.ascontiguousarray(values, dtype=np.float32)
    n_rows, n_cols = values.shape
    parts: list[bytes] = []
    seps = np.frombuffer(sep.encode("ascii"), dtype=np.uint8)
    end = np.frombuffer(row_end.encode("ascii"), dtype=np.uint8)
    start = np.frombuffer(row_start.encode("ascii"), dtype=np.uint8)
    for a in range(0, n_rows, chunk):
        block = values[a : a + chunk]
        n = block.shape[0]
        cells, ok = _fixed_cells(block)
        width = cells.shape[-1]
        if not ok.all():
            rr, cc = np.nonzero(~ok)
            texts = [_exact_text(v) for v in block[rr, cc].astype(np.float64).tolist()]
            cells[rr, cc] = _as_bytes(texts, width)
        pieces = [np.broadcast_to(start, (n, start.size))]
        if prefix is not None:
            pieces += [_as_bytes(prefix[a : a + n]), np.broadcast_to(seps, (n, seps.size))]
        if n_cols:
            with_sep = np.concatenate([cells, np.broadcast_to(seps, (n, n_cols, seps.size))], axis=2)
            body = with_sep.reshape(n, -1)[:, : -seps.size] if seps.size else with_sep.reshape(n, -1)
            pieces.append(body)
        elif prefix is not None:
            pieces.pop()  # no cells: no separator after the prefix
        pieces.append(np.broadcast_to(end, (n, end.size)))
        flat = np.concatenate(pieces, axis=1).ravel()
        parts.append(flat[flat != 0].tobytes())
    return b"".join(parts)


def encode_cells(values: np.ndarray) -> list[list[str]]:
    """The text :func:`encode_rows` writes for each cell of float32 ``values[rows, cols]``."""
    if values.shape[1] == 0:
        return [[] for _ in range(values.shape[0])]
    text = encode_rows(values).decode("ascii")
    return [row.split(",") for row in text.split("\n")[:-1]]
