"""Build a dataset store from a manifest of takes (``facts build-dataset``).

For every take, in manifest order (memory holds one take, or ``2 * jobs`` with worker
processes, never the corpus):

1. read the animation (:func:`facts.toolkit.formats.read_clip`; a bare array with the row's
   ``names`` and ``fps``), keep exactly the rig profile's controls in profile order
   (``--rig arkit|metahuman|auto``; ``auto`` detects the rig from the first take, falling
   back to a custom rig of that take's own control names); a missing control is an error
   naming the take and control, or is filled with the profile's neutral value under
   ``fill_missing`` (one warning says in how many takes, and which controls); a take whose
   values repeat an earlier take's (:class:`~facts.toolkit.hashing.SameContent`) is reported
   naming both, and refused when the two lie in different splits;
2. read the aligned file when the manifest gives one. It is per animation frame at the
   animation's own rate, so it must have the animation's frame rate and exactly its frame
   count (an error naming the manifest line otherwise). Both are then resampled to the
   dataset rate by the same linear interpolation (:mod:`facts.toolkit.curve_resample`),
   the visemes to exactly the animation's resampled frame count, so they stay frame-aligned
   at any rate; viseme rows are renormalised to sum to 1 afterwards;
   A take whose rows are not evenly spaced in real time (dropped frames in its timecodes, a
   drifting clock) is resampled at each row's real time (:func:`resample_values`);
3. takes shorter than the window T are reported and left out; the others are appended to
   ``frames.npy`` / ``visemes.npy`` and, for the training split, folded into the streaming
   normalisation statistics. A take with lost frames (tracking loss,
   :mod:`facts.toolkit.lost`) is stored as its tracked stretches of at least T frames, each
   its own take-table entry ``take@first-frame``, so no window overlaps a lost span; the
   frames left out and each take's lost spans are recorded in ``meta.json`` (``lost``), and
   ``BuildOptions.lost == "error"`` refuses such takes instead. A manifest column that says who
   performs each take (:func:`facts.datasets.styles.performer_column`) and is no style axis is
   kept in the take table, so that the evaluation's judges can read each take relative to its
   performer.

Splits (:mod:`facts.datasets.split`) and style vocabularies (:mod:`facts.datasets.styles`)
are decided from the manifest before any take is read, and every referenced file is checked
to exist first (a missing aligned file says to run ``facts align``), so most mistakes fail
in a second. Everything is written inside
:func:`facts.toolkit.atomic.atomic_dir`: an error or interruption leaves no directory that
looks like a dataset. Errors are :class:`FactsError` / :class:`FormatError` naming the
manifest line and column.
"""

from __future__ import annotations

import json
import multiprocessing
import os
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np

from facts import __version__
from facts.phonemes.aligned import read_aligned
from facts.phonemes.visemes import N_VISEMES, VISEMES
from facts.toolkit.atomic import atomic_dir
from facts.toolkit.clip import Clip
from facts.toolkit.curve_resample import resample_clip, resample_values, rows_uniform
from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.formats import read_clip
from facts.toolkit.hashing import SameContent, file_sha256, values_sha256
from facts.toolkit.input_files import file_kind
from facts.toolkit.limits import check_fps
from facts.toolkit.lost import DEFAULT_POLICY, LOST_KEY, lost_spans
from facts.toolkit.manifest import Manifest, ManifestRow, read_manifest
from facts.toolkit.name_orders import ORDERS
from facts.toolkit.progress import Progress
from facts.toolkit.rigs import RigProfile, detect_rig, get_rig

from .normalise import STD_FLOOR, RunningStats
from .split import SPLITS, SplitItem, assign_splits
from .store import FRAMES, META, SCHEMA, VISEME_FILE, NpyAppender, TakeTable, split_counts, write_store
from .styles import build_axes, n_codes, performer_column
from .window_index import window_starts

RIG_CHOICES = ("auto", "arkit", "metahuman")
# Lost frames (tracking loss) are left out of the dataset, or refuse the build.
LOST_CHOICES = ("leave-out", "error")
# Frame rates closer than this are the same rate (timecode-derived rates carry float noise).
FPS_TOLERANCE = 1e-3


@dataclass(frozen=True)
class BuildOptions:
    """Everything that decides a dataset's content (recorded in ``meta.json``)."""

    fps: float = 60.0
    window: int = 30
    stride: int = 1
    rig: str = "auto"
    styles: tuple[str, ...] | None = None
    labels: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    val: float = 0.1
    test: float = 0.0
    seed: int = 0
    holdout_sentences: float | None = None
    fill_missing: bool = False
    lost: str = "leave-out"

    def check(self) -> None:
        """Raise :class:`FactsError` for options that cannot build anything."""
        check_fps(self.fps, "--fps")
        if self.window < 1 or self.stride < 1:
            raise FactsError(f"--window ({self.window}) and --stride ({self.stride}) must be at least 1 frame")
        if self.rig not in RIG_CHOICES:
            raise FactsError(f"--rig must be one of {', '.join(RIG_CHOICES)}, got {self.rig!r}")
        if self.lost not in LOST_CHOICES:
            raise FactsError(f"--lost must be one of {', '.join(LOST_CHOICES)}, got {self.lost!r}")

    def to_json(self) -> dict[str, Any]:
        """JSON-ready form (tuples as lists)."""
        d = asdict(self)
        d["styles"] = None if self.styles is None else list(self.styles)
        d["labels"] = {k: list(v) for k, v in sorted(self.labels.items())}
        return d


@dataclass(frozen=True)
class SkippedTake:
    """A take left out of the dataset, and why."""

    take: str
    line: int
    frames: int
    reason: str


@dataclass(frozen=True)
class BuildReport:
    """What a build wrote: the final path, its meta, the skipped takes and the warnings."""

    path: Path
    meta: dict[str, Any]
    skipped: tuple[SkippedTake, ...]
    warnings: tuple[str, ...]

    def summary_lines(self) -> list[str]:
        """A short human summary (the CLI prints it)."""
        m = self.meta
        lines = [
            f"dataset: {self.path}  fingerprint {m['fingerprint'][:16]}",
            f"rig: {m['rig']} ({len(m['control_names'])} controls)  fps: {m['fps']:g}  "
            f"window: {m['window']}  stride: {m['stride']}",
            "styles: "
            + "; ".join(f"{a['name']} ({', '.join(a['labels'])})" for a in m["style_axes"])
            + f"  -> code width {m['n_style_codes']}",
        ]
        for split in SPLITS:
            c = m["splits"][split]
            if c["takes"]:
                lines.append(f"{split}: {c['takes']} takes, {c['seconds']:.1f} s, {c['windows']} windows")
        lost = m.get("lost") or {}
        if lost.get("takes"):
            lines.append(f"lost tracking: left out {lost['frames_left_out']} frames in {len(lost['takes'])} take(s); "
                         "no window overlaps a lost span")
        if self.skipped:
            lines.append(
                f"left out {len(self.skipped)} take(s) shorter than {m['window']} frames: "
                + ", ".join(s.take for s in self.skipped)
            )
        return lines


def _at(manifest: Path, row: ManifestRow, column: str, message: str) -> FormatError:
    """A problem with one take, pointing at its manifest line and column."""
    return FormatError(manifest, f"take {row.take!r}: {message}", line=row.line, column=column)


def _check_files(manifest: Manifest) -> None:
    for row in manifest.rows:
        for column in ("animation", "aligned"):
            p = getattr(row, column)
            kind = None if p is None else file_kind(p)
            if p is None or kind == "a regular file":
                continue
            problem = f"no such file {p}" if kind is None else f"{p} is {kind}, not a file"
            if column == "aligned" and kind is None:
                problem += (f": the aligned files are written by facts align --manifest {manifest.path} "
                            "(run it first), or empty the aligned column to build without visemes")
            raise _at(manifest.path, row, column, problem)
        if row.names is not None and row.names.lower() not in ORDERS and not Path(row.names).is_file():
            raise _at(manifest.path, row, "names", f"no such names file {row.names}")


@dataclass(frozen=True)
class LoadedTake:
    """One take ready to store: controls and visemes at the dataset rate, source hashes."""

    profile: RigProfile
    values: np.ndarray  # float32 [frames, N]
    visemes: np.ndarray | None  # float32 [frames, 16], None without an aligned file
    sources: tuple[dict[str, str], ...]
    lost: np.ndarray | None = None  # bool [frames]: frames drawn from lost rows, None without any
    filled: tuple[str, ...] = ()  # controls the take lacked, filled with neutral values (fill_missing)
    digest: str = ""  # hash of the take's values at its own rate (the same take filed twice hashes alike)


def _read_animation(
    manifest: Path, row: ManifestRow, profile: RigProfile | None, options: BuildOptions
) -> tuple[RigProfile, Clip, Clip, tuple[str, ...]]:
    """(profile, native-rate clip of its controls, the same at the dataset rate, the controls
    filled with neutral values).

    ``profile`` is ``None`` for the first take: it is then resolved from ``options.rig``
    (``auto``: detected from this take's control names). A bare array reads with the row's
    ``names`` and ``fps``.
    """
    try:
        clip = read_clip(row.animation, lost="error" if options.lost == "error" else DEFAULT_POLICY,
                         fps=row.fps, names=row.names)
        if profile is None:
            profile = detect_rig(clip.names).profile if options.rig == "auto" else get_rig(options.rig)
        filled = profile.match(clip.names).missing if options.fill_missing else ()
        native = profile.select(clip, fill_missing=options.fill_missing)
    except FactsError as e:
        raise _at(manifest, row, "animation", str(e)) from None
    same = abs(native.fps - options.fps) < FPS_TOLERANCE and rows_uniform(native)
    resampled = native if same else resample_clip(native, options.fps)
    return profile, native, resampled, filled


def _read_visemes(manifest: Path, row: ManifestRow, native: Clip, clip: Clip) -> np.ndarray | None:
    """float32 ``[clip frames, 16]`` viseme probabilities, or ``None`` without an aligned file."""
    if row.aligned is None:
        return None
    try:
        aligned = read_aligned(row.aligned)
    except FactsError as e:
        raise _at(manifest, row, "aligned", str(e)) from None
    if abs(aligned.fps - native.fps) >= FPS_TOLERANCE:
        raise _at(
            manifest,
            row,
            "aligned",
            f"the aligned file is at {aligned.fps:g} fps but the animation at "
            f"{native.fps:g} fps (align the animation at its own rate)",
        )
    if aligned.n_frames != native.n_frames:
        raise _at(
            manifest,
            row,
            "aligned",
            f"the aligned file has {aligned.n_frames} frames but the animation "
            f"{native.n_frames} (re-run facts align on this take)",
        )
    probs = aligned.viseme_probs
    if clip is not native:
        probs = resample_values(probs, native, clip.fps, n_out=clip.n_frames)
        probs = probs / np.maximum(probs.sum(axis=1, keepdims=True), 1e-12)
    return np.ascontiguousarray(probs, np.float32)


def _source_entry(manifest: Path, row: ManifestRow, column: str) -> dict[str, str]:
    p = Path(getattr(row, column))
    try:
        shown = os.path.relpath(p, manifest.parent)
    except ValueError:  # another drive on Windows
        shown = str(p)
    return {"take": row.take, "column": column, "path": shown, "sha256": file_sha256(p)}


def load_take(manifest: Path, row: ManifestRow, profile: RigProfile | None, options: BuildOptions) -> LoadedTake:
    """Read, select, check and resample one take (``profile`` None: resolve it from this take)."""
    profile, native, clip, filled = _read_animation(manifest, row, profile, options)
    visemes = _read_visemes(manifest, row, native, clip)
    sources = [_source_entry(manifest, row, "animation")]
    if row.aligned is not None:
        sources.append(_source_entry(manifest, row, "aligned"))
    lost = clip.extras.get(LOST_KEY)
    return LoadedTake(profile, clip.values, visemes, tuple(sources), None if lost is None else np.asarray(lost, bool),
                      filled, values_sha256(native.values))


def _loaded_takes(manifest: Manifest, options: BuildOptions, jobs: int) -> Iterator[tuple[ManifestRow, LoadedTake]]:
    """Each row with its loaded take, in manifest order; ``jobs > 1`` reads ahead in processes.

    At most ``2 * jobs`` takes are in flight, so memory stays bounded whatever the corpus.
    """
    rows = manifest.rows
    first = load_take(manifest.path, rows[0], None, options)
    yield rows[0], first
    if jobs <= 1 or len(rows) < 3:
        for row in rows[1:]:
            yield row, load_take(manifest.path, row, first.profile, options)
        return
    # spawn, not fork: the caller may have started threads (torch) that fork would break.
    pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"))
    try:
        pending: deque = deque()
        todo = iter(rows[1:])
        for row in islice(todo, 2 * jobs):
            pending.append((row, pool.submit(load_take, manifest.path, row, first.profile, options)))
        while pending:
            row, future = pending.popleft()
            result = future.result()
            nxt = next(todo, None)
            if nxt is not None:
                pending.append((nxt, pool.submit(load_take, manifest.path, nxt, first.profile, options)))
            yield row, result
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def build_dataset(
    manifest_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    options: BuildOptions = BuildOptions(),
    *,
    force: bool = False,
    jobs: int = 1,
    on_warning: Callable[[str], None] | None = None,
) -> BuildReport:
    """Build the dataset of ``manifest_path`` into ``out_dir`` (atomically); return a report.

    ``force`` replaces an existing ``out_dir`` once the new one is complete. ``jobs > 1``
    reads and resamples takes in that many worker processes (the result is identical).
    Warnings (rare style labels, unused ``labels``) go to ``on_warning`` as they are found
    and into the report.
    """
    options.check()
    if jobs < 1:
        raise FactsError(f"--jobs must be at least 1, got {jobs}")
    warnings: list[str] = []

    def warn(message: str) -> None:
        warnings.append(message)
        if on_warning is not None:
            on_warning(message)

    manifest = read_manifest(manifest_path)
    axes_report = build_axes(manifest, options.styles, options.labels)
    for w in axes_report.warnings:
        warn(w)
    axes = axes_report.axes
    _check_files(manifest)
    items = [
        SplitItem(row.take, tuple(row.styles[a] for a, _ in axes), row.sentence, row.split) for row in manifest.rows
    ]
    splits = assign_splits(
        items, val=options.val, test=options.test, seed=options.seed, holdout_sentences=options.holdout_sentences
    )
    every_row_split = all(row.split for row in manifest.rows)  # then the fractions are not used
    for name, fraction in (("val", options.val), ("test", options.test)):
        if fraction > 0 and name not in splits and not every_row_split:
            warn(
                f"--{name} {fraction:g} of {len(items)} takes gives no {name} take; "
                "pass a larger fraction or a split column"
            )
    out_dir = Path(out_dir)
    with atomic_dir(out_dir, overwrite=force, check_replace=_replaceable) as tmp:
        meta, takes, windows, skipped = _write_takes(manifest, axes, splits, options, tmp, warn, jobs)
        meta = write_store(tmp, meta, takes, windows)
    return BuildReport(out_dir, meta, tuple(skipped), tuple(warnings))


def _replaceable(out_dir: Path) -> None:
    """``--force`` replaces a facts dataset only: never a corpus, a home folder or the input."""
    try:
        is_dataset = json.loads((out_dir / META).read_text(encoding="utf-8")).get("schema") == SCHEMA
    except (OSError, ValueError, AttributeError):
        is_dataset = False
    if not is_dataset:
        raise FactsError(f"{out_dir}: exists and is not a facts dataset (no {META} of schema {SCHEMA}); "
                         "--force only replaces a dataset: name another output folder")


@dataclass(frozen=True)
class StoredTake:
    """One stretch of a take stored in the dataset: a whole take, or one tracked segment of a
    take with lost frames (its id then ``take@first-frame``)."""

    row: ManifestRow
    take: str
    split: str
    frames: int
    has_visemes: bool


@dataclass
class _Streams:
    """The arrays a build appends to, opened at the first take (its rig decides the width)."""

    tmp: Path
    visemes: NpyAppender
    frames: NpyAppender | None = None
    stats: RunningStats | None = None
    profile: RigProfile | None = None

    def open_for(self, profile: RigProfile) -> None:
        if self.frames is None:
            self.profile = profile
            self.frames = NpyAppender(self.tmp / FRAMES, len(profile.controls))
            self.stats = RunningStats(len(profile.controls))

    def append(self, take: LoadedTake, rows: slice, train: bool) -> None:
        assert self.frames is not None and self.stats is not None
        values = take.values[rows]
        self.frames.append(values)
        n = len(values)
        self.visemes.append(np.zeros((n, N_VISEMES), np.float32) if take.visemes is None else take.visemes[rows])
        if train:
            self.stats.update(values)

    def close(self) -> None:
        self.visemes.close()
        if self.frames is not None:
            self.frames.close()


def _segments(take: LoadedTake, window: int) -> tuple[list[tuple[int, int]], int]:
    """Tracked ``(start, stop)`` runs of at least ``window`` frames, and how many frames
    (lost, or in shorter runs) are left out. A take without lost frames is one run."""
    n = len(take.values)
    if take.lost is None or not take.lost.any():
        return [(0, n)], 0
    runs = lost_spans(~take.lost)
    kept = [(a, b) for a, b in runs if b - a >= window]
    return kept, n - sum(b - a for a, b in kept)


def _store_take(row: ManifestRow, take: LoadedTake, split: str, options: BuildOptions, streams: _Streams,
                lost_record: dict[str, Any]) -> list[StoredTake]:
    """Append a take's usable stretches (it is at least a window long); record its lost
    spans; return what was stored."""
    n = len(take.values)
    segments, left_out = _segments(take, options.window)
    if take.lost is not None and take.lost.any():
        lost_record["takes"][row.take] = [list(span) for span in lost_spans(take.lost)]
        lost_record["frames_left_out"] += left_out
    whole = segments == [(0, n)]
    stored = []
    for a, b in segments:
        streams.append(take, slice(a, b), split == "train")
        stored.append(StoredTake(row, row.take if whole else f"{row.take}@{a}", split, b - a, take.visemes is not None))
    return stored


def _skip(manifest: Manifest, row: ManifestRow, n: int, options: BuildOptions,
          warn: Callable[[str], None]) -> SkippedTake:
    skipped = SkippedTake(row.take, row.line, n,
                          f"{n} frames at {options.fps:g} fps, shorter than the {options.window}-frame window")
    warn(f"{manifest.path}: line {row.line}: take {row.take!r} left out: {skipped.reason}")
    return skipped


def _take_table(stored: Sequence[StoredTake], axes: list[tuple[str, tuple[str, ...]]], performer: str | None
                ) -> TakeTable:
    lengths = np.array([t.frames for t in stored], np.int64)
    label_of = {a: {label: i for i, label in enumerate(labels)} for a, labels in axes}
    return TakeTable(
        take=tuple(t.take for t in stored),
        offset=np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64),
        length=lengths,
        styles=np.array([[label_of[a][t.row.styles[a]] for a, _ in axes] for t in stored], np.int64).reshape(
            len(stored), len(axes)
        ),
        split=tuple(t.split for t in stored),
        sentence=tuple(t.row.sentence for t in stored),
        pair_group=tuple(t.row.pair_group for t in stored),
        has_visemes=np.array([t.has_visemes for t in stored], bool),
        performer=tuple(t.row.styles[performer] for t in stored) if performer else (),
    )


def _write_takes(
    manifest: Manifest,
    axes: list[tuple[str, tuple[str, ...]]],
    splits: Sequence[str],
    options: BuildOptions,
    tmp: Path,
    warn: Callable[[str], None],
    jobs: int,
) -> tuple[dict[str, Any], TakeTable, dict[str, np.ndarray], list[SkippedTake]]:
    """Stream every take into ``tmp``; return the meta, take table, windows and skipped takes."""
    streams = _Streams(tmp, NpyAppender(tmp / VISEME_FILE, N_VISEMES))
    stored: list[StoredTake] = []
    skipped: list[SkippedTake] = []
    sources: list[dict[str, str]] = []
    lost_record: dict[str, Any] = {"frames_left_out": 0, "takes": {}}
    split_of = dict(zip((r.take for r in manifest.rows), splits))
    same = SameContent()
    filled: dict[str, tuple[str, ...]] = {}
    try:
        with Progress(len(manifest.rows), "build-dataset", "take") as bar:
            for row, take in _loaded_takes(manifest, options, jobs):
                streams.open_for(take.profile)
                sources.extend(take.sources)
                bar.update(postfix=row.take)
                try:
                    repeat = same.add(f"take {row.take!r} (line {row.line}, split {split_of[row.take]})", take.digest,
                                      split_of[row.take])
                except FactsError as e:
                    raise FactsError(f"{manifest.path}: {e}") from None
                if repeat is not None:
                    warn(f"{manifest.path}: {repeat}")
                if take.filled:
                    filled[row.take] = take.filled
                if len(take.values) < options.window:
                    skipped.append(_skip(manifest, row, len(take.values), options, warn))
                    continue
                stored += _store_take(row, take, split_of[row.take], options, streams, lost_record)
    finally:
        streams.close()
    profile, stats = streams.profile, streams.stats
    assert profile is not None and stats is not None
    if filled:
        first, names = next(iter(filled.items()))
        shown = ", ".join(names[:4]) + (" ..." if len(names) > 4 else "")
        warn(f"{manifest.path}: --fill-missing filled controls with the rig's neutral value in {len(filled)} take(s) "
             f"(take {first!r}: {len(names)} of {len(profile.controls)}: {shown})")
    if lost_record["takes"]:
        warn(f"{manifest.path}: left out {lost_record['frames_left_out']} frames at {options.fps:g} fps around lost "
             f"tracking in {len(lost_record['takes'])} take(s) (no window overlaps a lost span)")
    if not stored:
        raise FactsError(
            f"{manifest.path}: every take is shorter than the {options.window}-frame window; nothing to build"
        )
    if stats.count == 0:
        raise FactsError(f"{manifest.path}: no take of the training split is at least {options.window} frames long")
    performer = performer_column(manifest.style_axes)
    # an actor axis already says who performs each take (and its datasets stay as they were built)
    takes = _take_table(stored, axes, None if performer in {a for a, _ in axes} else performer)
    windows = _windows(takes, options)
    meta = _meta(manifest, options, axes, profile, stats, takes, windows, skipped, lost_record, sources)
    return meta, takes, windows, skipped


def _windows(takes: TakeTable, options: BuildOptions) -> dict[str, np.ndarray]:
    windows = {}
    for split in SPLITS:
        rows = takes.in_split(split)
        windows[split] = window_starts(takes.offset[rows], takes.length[rows], options.window, options.stride)[0]
    return windows


def _meta(manifest: Manifest, options: BuildOptions, axes: list[tuple[str, tuple[str, ...]]], profile: RigProfile,
          stats: RunningStats, takes: TakeTable, windows: dict[str, np.ndarray], skipped: list[SkippedTake],
          lost_record: dict[str, Any], sources: list[dict[str, str]]) -> dict[str, Any]:
    """``meta.json``'s content (without the schema, file hashes and fingerprint)."""
    norm = stats.normaliser()
    meta = {
        "facts_version": __version__,
        "rig": profile.name,
        "control_names": list(profile.controls),
        "fps": float(options.fps),
        "window": int(options.window),
        "stride": int(options.stride),
        "frames": int(takes.length.sum()),
        "visemes": list(VISEMES),
        "style_axes": [{"name": a, "labels": list(labels)} for a, labels in axes],
        "n_style_codes": n_codes(axes),
        "normalisation": {
            "split": "train",
            "std_floor": STD_FLOOR,
            "mean": norm.mean.tolist(),
            "std": norm.std.tolist(),
            "min": norm.min.tolist(),
            "max": norm.max.tolist(),
        },
        "splits": split_counts(takes, windows, options.fps),
        "skipped": [asdict(s) for s in skipped],
        "lost": lost_record,
        "build": options.to_json(),
        "manifest": {"path": str(manifest.path.resolve()), "sha256": file_sha256(manifest.path)},
        "sources": sources,
    }
    return meta
