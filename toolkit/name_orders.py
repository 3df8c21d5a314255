"""Known column orders for blendshape arrays that carry no names (``.npy``, headerless CSV).

Many tools write weights as bare arrays of 51, 52 or 61 columns in one of a few orders
(:data:`ORDERS`): ``arkit`` (Apple's ARKit order, :data:`~facts.toolkit.arkit.ARKIT_52`; 51
columns: without ``tongueOut``), ``livelinkface`` (Live Link Face's order, 52 shapes or 61 with
its nine head and eye rotations), ``alphabetical`` (the ARKit names sorted; 51: without
``tongueOut``) and ``mediapipe`` (MediaPipe Face Landmarker's 52 categories: ``_neutral`` then
the 51 ARKit names but ``tongueOut`` in alphabetical order). Nothing here guesses: a column
count several orders fit is read only with an order named (:func:`resolve_names`), and
:func:`fitting_orders` says which fit. ``_neutral`` is a MediaPipe score, not a rig control:
readers drop it (:data:`DROPPED`).

Offers :data:`ORDERS`, :data:`DROPPED`, :func:`fitting_orders`, :func:`resolve_names` and
:func:`orders_hint`. Raises :class:`~facts.toolkit.errors.FormatError` naming the file for an
order that does not fit, and :class:`~facts.toolkit.errors.FactsError` for an unknown order
or an unreadable names file.
"""

from __future__ import annotations

import os
from pathlib import Path

from .arkit import ARKIT_52, LIVE_LINK_FACE_ORDER, LIVE_LINK_FACE_ROTATIONS
from .errors import FactsError, FormatError

_NO_TONGUE = tuple(n for n in ARKIT_52 if n != "tongueOut")

#: order name -> {column count: names}
ORDERS: dict[str, dict[int, tuple[str, ...]]] = {
    "arkit": {52: ARKIT_52, 51: _NO_TONGUE},
    "livelinkface": {52: LIVE_LINK_FACE_ORDER, 61: LIVE_LINK_FACE_ORDER + LIVE_LINK_FACE_ROTATIONS},
    "alphabetical": {52: tuple(sorted(ARKIT_52)), 51: tuple(sorted(_NO_TONGUE))},
    "mediapipe": {52: ("_neutral",) + tuple(sorted(_NO_TONGUE))},
}

#: Columns that are not rig controls and are dropped on reading (MediaPipe's neutral score).
DROPPED = ("_neutral",)


def fitting_orders(n_columns: int) -> list[str]:
    """The names of the known orders with ``n_columns`` columns."""
    return [name for name, sizes in ORDERS.items() if n_columns in sizes]


def orders_hint(n_columns: int) -> str:
    """``"52 columns fit the orders arkit, livelinkface, ...; pass --names ORDER or a names file"``."""
    fits = fitting_orders(n_columns)
    known = "fit the orders " + ", ".join(fits) if fits else "fit none of the known orders (" + ", ".join(
        f"{k}: {'/'.join(str(s) for s in sorted(v))}" for k, v in ORDERS.items()) + ")"
    return f"{n_columns} columns {known}; pass --names ORDER or a names file (one name per line)"


def resolve_names(spec: str, n_columns: int, path: str | os.PathLike[str] | None = None) -> tuple[str, ...]:
    """The ``n_columns`` names that ``spec`` (an order in :data:`ORDERS` or a names file) gives."""
    key = spec.strip().lower()
    if key in ORDERS:
        names = ORDERS[key].get(n_columns)
        if names is None:
            sizes = "/".join(str(s) for s in sorted(ORDERS[key]))
            raise FormatError(path, f"--names {key} has {sizes} columns but the array has {n_columns}; "
                              + orders_hint(n_columns))
        return names
    file = Path(spec)
    if not file.is_file():
        raise FactsError(f"--names {spec!r} is neither a known order ({', '.join(ORDERS)}) nor a names file")
    try:
        text = file.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise FactsError(f"{file}: cannot read the names file ({e})") from None
    names = tuple(n.strip() for line in text.splitlines() for n in line.split(",") if n.strip())
    if len(names) != n_columns:
        raise FormatError(path, f"the names file {file} gives {len(names)} names but the array has {n_columns} columns")
    return names
