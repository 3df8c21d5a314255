"""The dataset store: a self-describing, versioned directory of memory-mappable arrays.

Layout (schema ``facts.dataset`` version 1)::

    meta.json            schema, version, controls, rig, fps, window T, stride, style axes and
                         labels, normalisation statistics (train split), min/max, per-split
                         counts, build options, source file hashes, file hashes, fingerprint
    frames.npy           float32 [F, N]   every kept take's controls, raw rig units, back to back
    visemes.npy          float32 [F, 16]  per-frame viseme probabilities (zeros: no aligned file)
    takes.json           the take table (offset, length, style indices, split, take id,
                         sentence, pair group, has_visemes, performer), one column per key
    windows-<split>.npy  int64 [W]        start frames of the split's T-frame windows

:class:`NpyAppender` writes a ``.npy`` incrementally (the header is rewritten with the final
length; NumPy pads headers so this happens in place), so a build holds one take in memory at a
time. :func:`write_store` finishes a directory (normally the temporary one of
:func:`facts.toolkit.atomic.atomic_dir`). :func:`open_dataset` maps it back and refuses
unknown schema versions (:class:`SchemaVersionError`) and damaged stores
(:class:`FormatError` naming the file and what is wrong). By default it also checks every
file's SHA-256 against ``meta.json`` and that every stored value is finite, so training and
evaluation never run on a damaged store (0.23 s for an hour of a 52-control rig at 60 fps,
about 4 s per GB: ``bench/bench_dataset_verify.py``; ``verify=False`` skips it) and that
``meta.json`` still gives its fingerprint (an edited ``meta.json`` does not).
:data:`META_KEYS` is the one list of the keys ``meta.json`` must hold; :data:`META_SPEC` their
types and ranges (``fps`` above 0 and at most :data:`facts.toolkit.limits.MAX_FPS`, ``window``
and ``stride`` at least 1, distinct control names and labels, a code width that matches the
axes), checked whenever a store is opened; ``meta.json`` and ``takes.json`` are read through
:mod:`facts.toolkit.json_input` (bounded size and nesting).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from facts.phonemes.visemes import N_VISEMES, VISEMES
from facts.toolkit import limits
from facts.toolkit.errors import FactsError, FormatError, SchemaVersionError
from facts.toolkit.hashing import file_sha256
from facts.toolkit.input_files import check_input
from facts.toolkit.json_input import List, Map, Num, Obj, Str, check, read_json

from .split import SPLITS
from .styles import StyleAxes, n_codes
from .window_index import window_starts as _window_starts

SCHEMA = "facts.dataset"
VERSION = 1
KNOWN_VERSIONS = (1,)
META = "meta.json"
FRAMES = "frames.npy"
VISEME_FILE = "visemes.npy"
TAKES = "takes.json"
# The keys meta.json must hold for the store to open (write_store adds files and fingerprint).
META_KEYS = (
    "control_names", "rig", "fps", "window", "stride", "style_axes", "normalisation", "frames", "splits",
    "files", "fingerprint",
)
_NUMBERS = List(Num())
_COUNT = Num(0, whole=True)
META_SPEC = Obj({
    "control_names": List(Str(), min_len=1, unique=True),
    "rig": Str(),
    "fps": Num(0, limits.MAX_FPS, above=True),
    "window": Num(1, 1 << 20, whole=True),
    "stride": Num(1, 1 << 20, whole=True),
    "frames": _COUNT,
    "style_axes": List(Obj({"name": Str(), "labels": List(Str(), min_len=1, unique=True)})),
    "normalisation": Obj({"mean": _NUMBERS, "std": _NUMBERS, "min": _NUMBERS, "max": _NUMBERS}),
    "splits": Map(Obj(optional={"takes": _COUNT, "frames": _COUNT, "windows": _COUNT, "seconds": Num(0)})),
    "files": Map(Str()),
    "fingerprint": Str(),
}, optional={"n_style_codes": _COUNT, "visemes": List(Str())})
"""Types and ranges of the ``meta.json`` keys a store reads (:mod:`facts.toolkit.json_input`)."""
# Meta keys that describe where and by what a dataset was built, not what it holds.
_NOT_FINGERPRINTED = ("fingerprint", "facts_version", "manifest", "sources", "files")


def windows_file(split: str) -> str:
    """File name of a split's window index."""
    return f"windows-{split}.npy"


class NpyAppender:
    """A 2-D ``.npy`` file grown by appending row blocks; :meth:`close` fixes its header."""

    def __init__(self, path: str | os.PathLike[str], width: int, dtype: np.dtype | type = np.float32) -> None:
        self.path = Path(path)
        self.width = int(width)
        self.dtype = np.dtype(dtype)
        self.rows = 0
        self._f = open(self.path, "wb")
        self._header_len = self._write_header()

    def _write_header(self) -> int:
        self._f.seek(0)
        header = {
            "descr": np.lib.format.dtype_to_descr(self.dtype),
            "fortran_order": False,
            "shape": (self.rows, self.width),
        }
        np.lib.format.write_array_header_1_0(self._f, header)
        return self._f.tell()

    def append(self, block: np.ndarray) -> None:
        """Append ``[rows, width]`` (cast to the file's dtype)."""
        block = np.ascontiguousarray(block, self.dtype)
        if block.ndim != 2 or block.shape[1] != self.width:
            raise ValueError(f"block of shape {block.shape} does not have {self.width} columns")
        self._f.write(block.tobytes())
        self.rows += block.shape[0]

    def close(self) -> None:
        """Rewrite the header with the final row count and close the file."""
        end = self._f.tell()
        if self._write_header() != self._header_len:
            raise RuntimeError(f"{self.path}: the .npy header changed size; cannot finish in place")
        self._f.seek(end)
        self._f.close()


@dataclass(frozen=True)
class TakeTable:
    """One entry per kept take, in storage order (``offset`` increasing)."""

    take: tuple[str, ...]
    offset: np.ndarray
    length: np.ndarray
    styles: np.ndarray
    split: tuple[str, ...]
    sentence: tuple[str | None, ...]
    pair_group: tuple[str | None, ...]
    has_visemes: np.ndarray
    #: Who performs each take (the manifest's performer column where it is no style axis); empty: not known.
    performer: tuple[str | None, ...] = ()

    def __len__(self) -> int:
        return len(self.take)

    def index(self, take: str) -> int:
        """Row of take id ``take``; :class:`FactsError` if it is not in the dataset."""
        try:
            return self.take.index(take)
        except ValueError:
            raise FactsError(f"take {take!r} is not in the dataset") from None

    def in_split(self, split: str) -> np.ndarray:
        """int64 indices of the takes in ``split``."""
        return np.array([i for i, s in enumerate(self.split) if s == split], dtype=np.int64)

    def performer_of(self, row: int) -> str | None:
        """Who performs take ``row`` by the performer column; None without one (an actor axis tells it instead)."""
        return self.performer[row] if self.performer else None

    def frame_has_visemes(self) -> np.ndarray:
        """bool ``[F]``: whether each stored frame has viseme targets."""
        return np.repeat(self.has_visemes.astype(bool), self.length)

    def to_json(self) -> dict[str, Any]:
        """Column-wise JSON-ready dict (``performer`` only where known, so that other datasets are as before)."""
        out = {
            "take": list(self.take),
            "offset": self.offset.tolist(),
            "length": self.length.tolist(),
            "styles": self.styles.tolist(),
            "split": list(self.split),
            "sentence": list(self.sentence),
            "pair_group": list(self.pair_group),
            "has_visemes": self.has_visemes.astype(bool).tolist(),
        }
        if self.performer:
            out["performer"] = list(self.performer)
        return out

    @classmethod
    def from_json(cls, d: Mapping[str, Any], n_axes: int) -> "TakeTable":
        """Inverse of :meth:`to_json`; raises ``KeyError`` / ``ValueError`` on bad content."""
        k = len(d["take"])
        styles = np.asarray(d["styles"], np.int64).reshape(k, n_axes)
        table = cls(
            take=tuple(str(t) for t in d["take"]),
            offset=np.asarray(d["offset"], np.int64).reshape(k),
            length=np.asarray(d["length"], np.int64).reshape(k),
            styles=styles,
            split=tuple(str(s) for s in d["split"]),
            sentence=tuple(d["sentence"]),
            pair_group=tuple(d["pair_group"]),
            has_visemes=np.asarray(d["has_visemes"], bool).reshape(k),
            # datasets built before the column was kept have none
            performer=tuple(None if p is None else str(p) for p in d.get("performer") or ()),
        )
        if not (len(table.split) == len(table.sentence) == len(table.pair_group) == k) or (
                table.performer and len(table.performer) != k):
            raise ValueError("take table columns differ in length")
        return table


def _canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()


def fingerprint(meta: Mapping[str, Any]) -> str:
    """The dataset's identity: SHA-256 of its content-defining metadata and file hashes.

    Where the manifest lives and which facts version built it do not count; what was read
    (source hashes per take) and what was written (file hashes) do.
    """
    core = {k: v for k, v in meta.items() if k not in _NOT_FINGERPRINTED}
    core["source_hashes"] = [[s["take"], s["column"], s["sha256"]] for s in meta.get("sources", [])]
    core["file_hashes"] = meta.get("files", {})
    return hashlib.sha256(_canonical(core)).hexdigest()


def write_store(
    directory: str | os.PathLike[str], meta: dict[str, Any], takes: TakeTable, windows: Mapping[str, np.ndarray]
) -> dict[str, Any]:
    """Write the take table, window indices and ``meta.json`` into ``directory``.

    ``frames.npy`` and ``visemes.npy`` must already be there (closed). Adds ``schema``,
    ``version``, ``files`` (SHA-256 per file) and ``fingerprint`` to ``meta``; returns it.
    """
    directory = Path(directory)
    (directory / TAKES).write_text(json.dumps(takes.to_json()), encoding="utf-8")
    names = [FRAMES, VISEME_FILE, TAKES]
    for split in SPLITS:
        np.save(directory / windows_file(split), np.asarray(windows.get(split, np.zeros(0, np.int64)), np.int64))
        names.append(windows_file(split))
    meta = {"schema": SCHEMA, "version": VERSION, **meta}
    missing = [k for k in META_KEYS if k not in meta and k not in ("files", "fingerprint")]
    if missing:
        raise ValueError(f"dataset meta lacks {', '.join(missing)}")
    meta["files"] = {name: file_sha256(directory / name) for name in names}
    meta["fingerprint"] = fingerprint(meta)
    (directory / META).write_text(json.dumps(meta, indent=1), encoding="utf-8")
    return meta


class DatasetStore:
    """A dataset opened read-only; arrays are memory-mapped. Use :func:`open_dataset`."""

    def __init__(
        self,
        path: Path,
        meta: dict[str, Any],
        frames: np.ndarray,
        visemes: np.ndarray,
        takes: TakeTable,
        windows: dict[str, np.ndarray],
    ) -> None:
        self.path = path
        self.meta = meta
        self.frames = frames
        self.visemes = visemes
        self.takes = takes
        self._windows = windows
        self.control_names: tuple[str, ...] = tuple(meta["control_names"])
        self.rig: str = str(meta["rig"])
        self.fps = float(meta["fps"])
        self.window = int(meta["window"])
        self.stride = int(meta["stride"])
        self.style_axes: StyleAxes = [(a["name"], tuple(a["labels"])) for a in meta["style_axes"]]
        self.n_style_codes = n_codes(self.style_axes)
        norm = meta["normalisation"]
        self.mean, self.std, self.min, self.max = (
            np.asarray(norm[k], np.float32) for k in ("mean", "std", "min", "max")
        )
        self.fingerprint: str = str(meta["fingerprint"])
        self.splits: dict[str, dict[str, Any]] = dict(meta["splits"])

    def __repr__(self) -> str:
        return (
            f"DatasetStore({str(self.path)!r}, frames={self.frames.shape[0]}, "
            f"controls={len(self.control_names)}, fingerprint={self.fingerprint[:12]})"
        )

    def _check_split(self, split: str) -> None:
        if split not in SPLITS:
            raise FactsError(f"unknown split {split!r}; splits: {', '.join(SPLITS)}")

    def _index(self, split: str, window: int | None) -> tuple[np.ndarray, np.ndarray]:
        self._check_split(split)
        rows = self.takes.in_split(split)
        if window is None or int(window) == self.window:
            starts = np.asarray(self._windows[split], np.int64)
            # Stored starts are ordered by take offset, so a sorted search finds each one's take.
            take = np.searchsorted(self.takes.offset, starts, side="right") - 1
            return starts, take
        starts, local = _window_starts(self.takes.offset[rows], self.takes.length[rows], int(window), self.stride)
        return starts, rows[local]

    def window_starts(self, split: str, window: int | None = None) -> np.ndarray:
        """int64 ``[W]`` start frames of ``split``'s windows (another ``window`` T recomputes them)."""
        return self._index(split, window)[0]

    def window_takes(self, split: str, window: int | None = None) -> np.ndarray:
        """int64 ``[W]``: the take-table row of each window."""
        return self._index(split, window)[1]

    def window_styles(self, split: str, window: int | None = None) -> np.ndarray:
        """int64 ``[W, A]``: each window's style label index per axis."""
        return self.takes.styles[self.window_takes(split, window)]

    def shortest_take(self, split: str | None = None) -> int:
        """Frames in the shortest kept take (of ``split``, or of all splits)."""
        rows = np.arange(len(self.takes)) if split is None else self.takes.in_split(split)
        return int(self.takes.length[rows].min()) if len(rows) else 0

    def verify(self) -> None:
        """Check every file's SHA-256 against ``meta.json`` and that the stored values are
        finite; :class:`FormatError` naming the file (and first bad frame) otherwise."""
        for name, digest in self.meta["files"].items():
            if file_sha256(self.path / name) != digest:
                raise _damaged(self.path / name, "its content hash differs from the one in meta.json")
        for name, array in ((FRAMES, self.frames), (VISEME_FILE, self.visemes)):
            for start in range(0, len(array), _CHUNK_ROWS):
                bad = ~np.isfinite(array[start:start + _CHUNK_ROWS]).all(axis=1)
                if bad.any():
                    frame = start + int(np.argmax(bad))
                    raise FormatError(self.path / name, "damaged dataset: a value is not finite (NaN or infinite)",
                                      frame=frame)
        if fingerprint(self.meta) != self.fingerprint:
            raise _damaged(self.path / META, "its content differs from its fingerprint (the file was edited)")


_CHUNK_ROWS = 1 << 16


def _damaged(path: Path, what: str) -> FormatError:
    return FormatError(path, f"damaged dataset: {what} (rebuild it with facts build-dataset)")


def _load_npy(path: Path) -> np.ndarray:
    if not path.exists():
        raise _damaged(path, "the file is missing")
    check_input(path)
    try:
        return np.load(path, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise _damaged(path, f"cannot map it ({e})") from None


def _read_meta(path: Path) -> dict[str, Any]:
    mpath = path / META
    if not mpath.exists():
        raise FormatError(path, f"not a facts dataset (no {META})")
    meta = read_json(mpath, "meta.json")
    if not isinstance(meta, dict) or meta.get("schema") != SCHEMA:
        raise FormatError(mpath, f"not a facts dataset (schema is not {SCHEMA!r})")
    if meta.get("version") not in KNOWN_VERSIONS:
        raise SchemaVersionError(mpath, SCHEMA, meta.get("version"), KNOWN_VERSIONS)
    for key in META_KEYS:
        if key not in meta:
            raise _damaged(mpath, f"meta.json lacks {key!r}")
    check(meta, META_SPEC, mpath, "meta.json")
    axes = [(a["name"], tuple(a["labels"])) for a in meta["style_axes"]]
    if "n_style_codes" in meta and meta["n_style_codes"] != n_codes(axes):
        raise _damaged(mpath, f"meta.json field 'n_style_codes' is {meta['n_style_codes']} but the style axes make "
                       f"a code of {n_codes(axes)}")
    return meta


def _check_takes(path: Path, takes: TakeTable, n_frames: int, axes: StyleAxes) -> None:
    ends = takes.offset + takes.length
    if len(takes) and (takes.offset[0] != 0 or (takes.offset[1:] != ends[:-1]).any() or ends[-1] != n_frames):
        raise _damaged(path, f"take offsets and lengths do not tile the {n_frames} stored frames")
    sizes = np.array([len(labels) for _, labels in axes], np.int64)
    if ((takes.styles < 0) | (takes.styles >= sizes)).any():
        raise _damaged(path, "a style index is outside its axis's labels")
    if any(s not in SPLITS for s in takes.split):
        raise _damaged(path, "a take has an unknown split")


def open_dataset(path: str | os.PathLike[str], verify: bool = True) -> DatasetStore:
    """Open a dataset directory written by ``facts build-dataset``.

    Structural checks (shapes, take table, window ranges) always run; ``verify`` also
    re-hashes every file and checks the values are finite. Raises :class:`FactsError`, :class:`FormatError` or
    :class:`SchemaVersionError`.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise FactsError(f"{path}: a file, not a dataset directory (facts build-dataset writes one)")
    if not path.is_dir():
        raise FactsError(f"{path}: no such dataset directory")
    meta = _read_meta(path)
    names = list(meta["control_names"])
    n_frames = int(meta["frames"])
    frames = _load_npy(path / FRAMES)
    visemes = _load_npy(path / VISEME_FILE)
    if frames.dtype != np.float32 or frames.shape != (n_frames, len(names)):
        raise _damaged(
            path / FRAMES, f"expected float32 [{n_frames}, {len(names)}], found {frames.dtype} {list(frames.shape)}"
        )
    if visemes.dtype != np.float32 or visemes.shape != (n_frames, N_VISEMES):
        raise _damaged(
            path / VISEME_FILE,
            f"expected float32 [{n_frames}, {N_VISEMES}], found {visemes.dtype} {list(visemes.shape)}",
        )
    if tuple(meta.get("visemes", VISEMES)) != VISEMES:
        raise FormatError(path / META, f"viseme set {meta['visemes']} differs from this build's {VISEMES}")
    axes: StyleAxes = [(a["name"], tuple(a["labels"])) for a in meta["style_axes"]]
    tpath = path / TAKES
    if not tpath.exists():
        raise _damaged(tpath, "the file is missing")
    try:
        takes = TakeTable.from_json(read_json(tpath, "takes.json"), len(axes))
    except (KeyError, ValueError, TypeError) as e:
        raise _damaged(tpath, f"unreadable take table ({type(e).__name__}: {e})") from None
    _check_takes(tpath, takes, n_frames, axes)
    windows: dict[str, np.ndarray] = {}
    for split in SPLITS:
        wpath = path / windows_file(split)
        starts = _load_npy(wpath)
        expected = int(meta["splits"].get(split, {}).get("windows", 0))
        if starts.ndim != 1 or starts.dtype != np.int64 or len(starts) != expected:
            raise _damaged(wpath, f"expected {expected} int64 window starts, found {starts.dtype} {list(starts.shape)}")
        if len(starts) and (starts.min() < 0 or starts.max() + int(meta["window"]) > n_frames):
            raise _damaged(wpath, "a window runs outside the stored frames")
        windows[split] = starts
    for key in ("mean", "std", "min", "max"):
        if len(meta["normalisation"].get(key, ())) != len(names):
            raise _damaged(path / META, f"normalisation {key!r} does not have {len(names)} values")
    store = DatasetStore(path, meta, frames, visemes, takes, windows)
    if verify:
        store.verify()
    return store


def split_counts(
    takes: TakeTable, windows: Mapping[str, np.ndarray], fps: float, splits: Sequence[str] = SPLITS
) -> dict[str, dict[str, Any]]:
    """Per split: takes, frames, seconds and windows (what ``meta.json`` records)."""
    out = {}
    for split in splits:
        rows = takes.in_split(split)
        frames = int(takes.length[rows].sum()) if len(rows) else 0
        out[split] = {
            "takes": int(len(rows)),
            "frames": frames,
            "seconds": frames / fps,
            "windows": int(len(windows.get(split, ()))),
        }
    return out
