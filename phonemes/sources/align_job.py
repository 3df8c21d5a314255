"""Aligning takes: phone sources, one take, and a batch over a manifest.

A *phone source* (:class:`PhoneSource`) turns one take's inputs into an
:class:`~facts.phonemes.aligned.AlignedTake` at the animation's frame times:

- :class:`OnnxSource`: the ONNX recogniser (:mod:`facts.phonemes.recogniser`), the blank
  policy (:mod:`facts.phonemes.posterior`) and linear interpolation to the animation frames
  (:mod:`facts.phonemes.frame_align`);
- :class:`TextGridSource`: phone intervals from a Praat TextGrid
  (:mod:`facts.phonemes.sources.textgrid_source`);
- :class:`PocketsphinxSource`: phone intervals from forced alignment of a transcript
  (:mod:`facts.phonemes.sources.pocketsphinx_aligner`).

Timing: animation frame ``i`` is at ``i / fps``; ``offset_s`` is when the audio starts on
the animation's clock (positive: the audio starts late). For the recogniser the audio is
shifted by the offset and then padded with silence or cut to the animation's span
(``frames / fps`` seconds); a length mismatch beyond ``tolerance_s`` is reported as a
warning (the tolerance changes no output, so it is not part of the provenance). Interval
sources shift their intervals by the offset.

:func:`align_take` aligns one take; :func:`align_manifest` aligns the takes of a manifest
(optionally one shard of them, on several worker threads sharing one model), skipping takes
whose output already holds the same provenance (source identity, input hashes and options),
and writes every output atomically. Rows without an ``aligned`` path are written to an output
folder, and a copy of the manifest with that column filled in is written beside them
(:attr:`BatchSummary.manifest`), so ``facts build-dataset`` can read it; without a folder the
batch is refused before any work. Errors a user can cause raise
:class:`~facts.toolkit.errors.FactsError`; in a batch they are collected per take.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from facts.toolkit.atomic import protect_inputs
from facts.toolkit.errors import FactsError, FormatError
from facts.toolkit.hashing import file_sha256
from facts.toolkit.manifest import output_path, read_manifest, row_record, write_manifest
from facts.toolkit.progress import Progress

from ..aligned import AlignedTake, read_aligned, write_aligned
from ..frame_align import logprobs_at, n_recogniser_frames, visemes_at
from ..inventory import Inventory
from ..posterior import PosteriorOptions, frame_energy_db, viseme_posterior
from ..recogniser import RATE, check_samples
from ..viseme_map import token_visemes

if TYPE_CHECKING:
    from ..recogniser import Recogniser

SOURCES = ("onnx", "textgrid", "pocketsphinx")
PROVENANCE_SCHEMA = "facts.align-provenance"
PROVENANCE_VERSION = 1


@dataclass(frozen=True)
class TakeInputs:
    """What one take is aligned from and where its aligned file goes."""

    take: str
    animation: Path
    output: Path
    audio: Path | None = None
    textgrid: Path | None = None
    transcript: str | None = None
    offset_s: float = 0.0
    names: str | None = None  # a bare array's column names (an order or a names file), from the manifest
    fps: float | None = None  # the take's rate when its file gives none, from the manifest


@dataclass(frozen=True)
class AlignOptions:
    """Options shared by every source: the animation rate override and the length tolerance."""

    fps: float | None = None
    tolerance_s: float = 0.1


@dataclass
class AlignResult:
    """An aligned take and the warnings raised while making it."""

    take: AlignedTake
    warnings: list[str] = field(default_factory=list)


@dataclass
class TakeContext:
    """What a source needs besides the inputs: the animation's frame times and rate, the
    length tolerance, the provenance to store, and where warnings go."""

    frame_times: np.ndarray
    fps: float
    tolerance_s: float
    provenance: dict[str, Any]
    warnings: list[str] = field(default_factory=list)

    @property
    def span_s(self) -> float:
        """The animation's length in seconds (frames / fps)."""
        return len(self.frame_times) / self.fps

    def check_length(self, audio_s: float, offset_s: float) -> None:
        """Warn when the audio (shifted by ``offset_s``) and the animation differ in length."""
        gap = (audio_s + offset_s) - self.span_s
        if gap < -self.tolerance_s:
            self.warnings.append(f"audio ends {-gap:.3f} s before the animation; the rest is aligned as silence")
        elif gap > self.tolerance_s:
            self.warnings.append(f"audio runs {gap:.3f} s past the animation; the extra is ignored")


class PhoneSource(Protocol):
    """Something that gives per-frame phones for a take."""

    name: str
    #: The :class:`TakeInputs` fields this source reads (besides ``animation``).
    needs: tuple[str, ...]

    def identity(self) -> dict[str, Any]:
        """What determines this source's output besides the inputs (hashes, options)."""
        ...

    def align(self, inputs: TakeInputs, ctx: TakeContext) -> AlignedTake:
        """The aligned take for ``inputs`` at the animation's frame times ``ctx.frame_times``."""
        ...


def _read_audio_16k(path: Path) -> np.ndarray:
    """Mono 16 kHz samples of ``path``; empty audio and NaN refused (naming the file)."""
    from facts.toolkit.wav import read_audio

    audio = read_audio(path, mono=True)
    x = check_samples(audio.samples, path)
    if audio.rate != RATE:
        from facts.toolkit.resample import resample_audio

        x = resample_audio(x, audio.rate, RATE, source=path)
    return x


def audio_for_span(x: np.ndarray, offset_s: float, span_s: float) -> np.ndarray:
    """16 kHz audio on the animation's clock: shifted by ``offset_s``, padded/cut to ``span_s``."""
    shift = int(round(offset_s * RATE))
    need = int(math.ceil(span_s * RATE - 1e-9))
    out = np.zeros(need, dtype=np.float32)
    src_from = max(0, -shift)
    dst_from = max(0, shift)
    n = max(0, min(x.shape[0] - src_from, need - dst_from))
    if n:
        out[dst_from : dst_from + n] = x[src_from : src_from + n]
    return out


class OnnxSource:
    """Phones from the ONNX recogniser; see the module docstring."""

    name = "onnx"
    needs = ("audio",)

    def __init__(self, recogniser: Recogniser, posterior: PosteriorOptions = PosteriorOptions(),
                 show_progress: bool = False) -> None:
        self.recogniser = recogniser
        self.posterior = posterior
        self.show_progress = show_progress
        self.inventory: Inventory = recogniser.inventory
        self._ids = token_visemes(self.inventory.tokens)

    def identity(self) -> dict[str, Any]:
        r = self.recogniser
        return {
            "model_sha256": r.sha256,
            "vocab_sha256": self.inventory.sha256,
            "chunk_frames": r.chunk_frames,
            "context_frames": r.context_frames,
            "posterior": self.posterior.as_dict(),
            "frame_time": "window centre 0.020 n + 0.0125 s; animation i / fps; linear",
        }

    def align(self, inputs: TakeInputs, ctx: TakeContext) -> AlignedTake:
        x = _read_audio_16k(inputs.audio)
        ctx.check_length(x.shape[0] / RATE, inputs.offset_s)
        x = audio_for_span(x, inputs.offset_s, ctx.span_s)
        lp = self.recogniser.log_probs_16k(x, show_progress=self.show_progress)
        energy = frame_energy_db(x, n_recogniser_frames(x.shape[0]))
        vis50 = viseme_posterior(lp, self._ids, self.inventory.blank, self.posterior, energy)
        return AlignedTake(
            phoneme_logprobs=logprobs_at(lp, ctx.frame_times, self.inventory.blank),
            viseme_probs=visemes_at(vis50, ctx.frame_times),
            frame_times=ctx.frame_times,
            fps=ctx.fps,
            tokens=self.inventory.tokens,
            phone_source=self.name,
            provenance=ctx.provenance,
        )


def _shift(intervals: list[Any], offset_s: float) -> list[Any]:
    if not offset_s:
        return intervals
    return [dataclasses.replace(iv, start=iv.start + offset_s, end=iv.end + offset_s) for iv in intervals]


class TextGridSource:
    """Phones from a TextGrid tier (:mod:`facts.phonemes.sources.textgrid_source`)."""

    name = "textgrid"
    needs = ("textgrid",)

    def __init__(self, inventory: Inventory, tier: str = "phones") -> None:
        self.inventory = inventory
        self.tier = tier

    def identity(self) -> dict[str, Any]:
        return {"vocab_sha256": self.inventory.sha256, "tier": self.tier}

    def align(self, inputs: TakeInputs, ctx: TakeContext) -> AlignedTake:
        from ..phone_intervals import aligned_from_intervals
        from .textgrid_source import intervals_from_textgrid

        intervals = intervals_from_textgrid(inputs.textgrid, self.tier, self.inventory)
        if intervals:
            # The tier stands for the audio: a TextGrid of another take shows up as a length gap.
            ctx.check_length(max(iv.end for iv in intervals), inputs.offset_s)
        intervals = _shift(intervals, inputs.offset_s)
        return aligned_from_intervals(intervals, ctx.frame_times, ctx.fps, self.inventory, self.name, ctx.provenance)


class PocketsphinxSource:
    """Phones by forced alignment of a transcript (:mod:`facts.phonemes.sources.pocketsphinx_aligner`)."""

    name = "pocketsphinx"
    needs = ("audio", "transcript")

    def __init__(self, inventory: Inventory, pronounce: dict[str, str] | None = None) -> None:
        self.inventory = inventory
        self.pronounce = dict(pronounce or {})

    def identity(self) -> dict[str, Any]:
        return {"vocab_sha256": self.inventory.sha256, "pronounce": dict(sorted(self.pronounce.items()))}

    def align(self, inputs: TakeInputs, ctx: TakeContext) -> AlignedTake:
        from facts.toolkit.wav import read_audio

        from ..phone_intervals import aligned_from_intervals
        from .pocketsphinx_aligner import align_transcript

        audio = read_audio(inputs.audio, mono=True)
        ctx.check_length(audio.duration, inputs.offset_s)
        intervals = align_transcript(audio, inputs.transcript or "", self.inventory, self.pronounce)
        intervals = _shift(intervals, inputs.offset_s)
        return aligned_from_intervals(intervals, ctx.frame_times, ctx.fps, self.inventory, self.name, ctx.provenance)


def _check_inputs(inputs: TakeInputs, source: PhoneSource) -> None:
    for need in source.needs:
        if getattr(inputs, need) in (None, ""):
            raise FactsError(f"take {inputs.take!r}: the {source.name} source needs {need}, and none was given")
    if not math.isfinite(inputs.offset_s):
        raise FactsError(f"take {inputs.take!r}: the audio offset must be a finite number of seconds, "
                         f"got {inputs.offset_s}")
    for name in ("animation", "audio", "textgrid"):
        p = getattr(inputs, name)
        if p is not None and (name == "animation" or name in source.needs) and not Path(p).is_file():
            raise FormatError(p, f"no such {name} file")


def provenance_for(inputs: TakeInputs, source: PhoneSource, options: AlignOptions) -> dict[str, Any]:
    """The provenance an output for ``inputs`` carries (and a re-run compares)."""
    from facts import __version__

    hashes: dict[str, str] = {"animation": file_sha256(inputs.animation)}
    paths: dict[str, str] = {"animation": str(inputs.animation)}
    for name in ("audio", "textgrid"):
        p = getattr(inputs, name)
        if p is not None and name in source.needs:
            hashes[name] = file_sha256(p)
            paths[name] = str(p)
    if "transcript" in source.needs and inputs.transcript is not None:
        hashes["transcript"] = hashlib.sha256(inputs.transcript.encode("utf-8")).hexdigest()
    return {
        "schema": PROVENANCE_SCHEMA,
        "version": PROVENANCE_VERSION,
        "facts_version": __version__,
        "phone_source": source.name,
        "source": source.identity(),
        "inputs": hashes,
        "options": {"offset_s": float(inputs.offset_s), "fps": inputs.fps or options.fps},
        "paths": paths,
    }


def same_provenance(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether two provenances describe the same work (file locations may differ)."""
    return {k: v for k, v in a.items() if k != "paths"} == {k: v for k, v in b.items() if k != "paths"}


def align_take(
    inputs: TakeInputs, source: PhoneSource, options: AlignOptions = AlignOptions(),
    provenance: dict[str, Any] | None = None,
) -> AlignResult:
    """Align one take (nothing is written)."""
    from facts.toolkit.formats import read_clip

    _check_inputs(inputs, source)
    clip = read_clip(inputs.animation, fps=inputs.fps or options.fps, names=inputs.names)
    if provenance is None:
        provenance = provenance_for(inputs, source, options)
    ctx = TakeContext(clip.frame_times(), clip.fps, options.tolerance_s, provenance)
    take = source.align(inputs, ctx)
    if take.n_frames != clip.n_frames:
        raise FactsError(f"take {inputs.take!r}: {take.n_frames} aligned frames for {clip.n_frames} animation frames")
    return AlignResult(take, ctx.warnings)


def parse_shard(text: str) -> tuple[int, int]:
    """``"K/N"`` -> ``(K, N)`` with ``1 <= K <= N``: take every N-th take from the K-th."""
    try:
        k_s, n_s = text.split("/")
        k, n = int(k_s), int(n_s)
    except ValueError:
        raise FactsError(f"--shard {text!r}: expected K/N, e.g. 2/8") from None
    if not 1 <= k <= n:
        raise FactsError(f"--shard {text!r}: K must be between 1 and N")
    return k, n


def shard_rows(rows: Sequence[Any], shard: tuple[int, int] | None) -> list[Any]:
    """The rows of shard ``(K, N)``: every N-th row starting with the K-th (1-based)."""
    if shard is None:
        return list(rows)
    k, n = shard
    return list(rows)[k - 1 :: n]


@dataclass
class BatchSummary:
    """What a batch did: takes written, skipped as up to date, failed (take, message), and the
    filled-in manifest it wrote (None when every row already named its aligned file)."""

    written: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)
    warnings: list[tuple[str, str]] = field(default_factory=list)
    manifest: Path | None = None


def _up_to_date(path: Path, provenance: dict[str, Any]) -> bool:
    if not path.is_file():
        return False
    try:
        return same_provenance(read_aligned(path).provenance, provenance)
    except FactsError:
        return False


def inputs_from_row(row: Any, source: PhoneSource, out_dir: Path | None) -> TakeInputs:
    """A manifest row's :class:`TakeInputs` (output: its ``aligned`` path, else ``out_dir``)."""
    output = row.aligned
    if output is None:
        if out_dir is None:
            raise FactsError(f"take {row.take!r} (line {row.line}): no 'aligned' path in the manifest and no -o folder")
        output = output_path(out_dir, row.take, ".aligned.npz")
    return TakeInputs(
        take=row.take,
        animation=row.animation,
        output=Path(output),
        audio=row.audio,
        textgrid=row.textgrid,
        transcript=row.transcript or row.sentence,
        offset_s=row.offset,
        names=row.names,
        fps=row.fps,
    )


def align_manifest(
    manifest: str | os.PathLike[str],
    source: PhoneSource,
    options: AlignOptions = AlignOptions(),
    *,
    workers: int = 1,
    shard: tuple[int, int] | None = None,
    force: bool = False,
    out_dir: Path | None = None,
) -> BatchSummary:
    """Align the takes of ``manifest`` (one shard of them), skipping up-to-date outputs.

    Rows without an ``aligned`` path go to ``out_dir``; then ``out_dir/<stem>-aligned<suffix>``
    is the whole manifest with that column filled (the same file from every shard).
    """
    table = read_manifest(manifest)
    unnamed = [row for row in table.rows if row.aligned is None]
    if unnamed and out_dir is None:
        first = unnamed[0]
        raise FactsError(f"{table.path}: {len(unnamed)} of {len(table)} takes have no 'aligned' path (first: line "
                         f"{first.line}, take {first.take!r}); add an 'aligned' column or give -o DIR")
    rows = shard_rows(table.rows, shard)
    summary = BatchSummary()
    # No take's aligned output may replace an input of any take (the manifest's own files).
    protected = {getattr(r, col): f"{table.path} line {r.line}, column {col!r}" for r in table.rows
                 for col in ("animation", "audio", "textgrid") if getattr(r, col) is not None}
    protected[table.path] = "the manifest"

    def one(row: Any) -> tuple[str, str, list[str]]:
        inputs = inputs_from_row(row, source, out_dir)
        _check_inputs(inputs, source)
        provenance = provenance_for(inputs, source, options)
        if not force and _up_to_date(inputs.output, provenance):
            return row.take, "skipped", []
        result = align_take(inputs, source, options, provenance)
        write_aligned(inputs.output, result.take)
        return row.take, "written", result.warnings

    with (protect_inputs(protected), Progress(len(rows), "aligning", "take") as bar,
          ThreadPoolExecutor(max_workers=max(1, workers)) as pool):
        futures = {pool.submit(one, row): row for row in rows}
        for fut in as_completed(futures):
            row = futures[fut]
            try:
                take, status, warns = fut.result()
            except FactsError as e:
                summary.failed.append((row.take, str(e)))
            else:
                (summary.skipped if status == "skipped" else summary.written).append(take)
                summary.warnings += [(take, w) for w in warns]
            bar.update(postfix=f"{len(summary.failed)} failed" if summary.failed else "")
    if unnamed and out_dir is not None:
        filled = out_dir / f"{table.path.stem}-aligned{table.path.suffix}"
        records = [row_record(r, out_dir, aligned=r.aligned or output_path(out_dir, r.take, ".aligned.npz"))
                   for r in table.rows]
        summary.manifest = write_manifest(filled, records)
    return summary
