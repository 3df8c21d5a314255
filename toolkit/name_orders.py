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

A names file is text (one name per line, or comma separated), JSON (a list of names, or an
object whose ``names`` is one) or a ``.npy`` of strings (FACEGOOD ships its channel names so,
saved by Python 2 as bytes: read as UTF-8).

Offers :data:`ORDERS`, :data:`DROPPED`, :func:`fitting_orders`, :func:`resolve_names`,
:func:`read_names_file`, :func:`names_in_npy` and :func:`orders_hint`. Raises
:class:`~facts.toolkit.errors.FormatError` naming the file for an order that does not fit, and
:class:`~facts.toolkit.errors.FactsError` for an unknown order or an unreadable names file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from .arkit import ARKIT_52, LIVE_LINK_FACE_ORDER, LIVE_LINK_FACE_ROTATIONS
from .errors import FactsError, FormatError
from .versioned_npz import load_npy

_NPY_MAGIC = b"\x93NUMPY"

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
    return f"{n_columns} columns {known}; pass --names ORDER or a names file (text, JSON or a .npy of names)"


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
    names = read_names_file(Path(spec), spec)
    if len(names) != n_columns:
        raise FormatError(path, f"the names file {spec} gives {len(names)} names but the array has {n_columns} columns")
    return names


def names_in_npy(path: str | os.PathLike[str]) -> tuple[str, ...] | None:
    """The names a ``.npy`` of strings holds (bytes read as UTF-8), or None when it holds something else."""
    arr = load_npy(path)
    if arr.dtype.kind not in "US" or arr.ndim > 2 or (arr.ndim == 2 and 1 not in arr.shape):
        return None
    items = arr.reshape(-1).tolist()
    try:
        return tuple((n.decode("utf-8") if isinstance(n, bytes) else n).strip() for n in items)
    except UnicodeDecodeError as e:
        raise FormatError(path, f"a names .npy whose names are not UTF-8 ({e.reason} at byte {e.start})") from None


def read_names_file(file: Path, spec: str | None = None) -> tuple[str, ...]:
    """The names in a text, JSON or ``.npy`` names file (see the module doc)."""
    shown = spec or str(file)
    if not file.is_file():
        raise FactsError(f"--names {shown!r} is neither a known order ({', '.join(ORDERS)}) nor a names file")
    try:
        raw = file.read_bytes()
    except OSError as e:
        raise FactsError(f"{file}: cannot read the names file ({e.strerror})") from None
    if raw.startswith(_NPY_MAGIC):
        names = names_in_npy(file)
        if names is None:
            shape = load_npy(file).shape
            raise FactsError(f"{file}: a .npy names file must hold strings, one per column; this one holds "
                             f"numbers of shape {shape} (weights? pass them as the take, and the names with --names)")
    else:
        try:
            text = raw.decode("utf-8-sig")
        except UnicodeDecodeError as e:
            raise FactsError(f"{file}: the names file is not UTF-8 text, JSON or a .npy of names (byte {e.start})") \
                from None
        names = _json_names(file, text) if text.lstrip().startswith(("[", "{")) else \
            tuple(n.strip() for line in text.splitlines() for n in line.split(","))
    names = tuple(n for n in names if n)
    if not names:
        raise FactsError(f"{file}: the names file holds no names")
    return names


def _json_names(file: Path, text: str) -> tuple[str, ...]:
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as e:
        raise FactsError(f"{file}: the names file is not valid JSON ({getattr(e, 'msg', e)})") from None
    names = doc.get("names") if isinstance(doc, dict) else doc
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise FactsError(f"{file}: a JSON names file is a list of strings, or an object whose \"names\" is one")
    return tuple(n.strip() for n in names)
