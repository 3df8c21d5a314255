"""Style transfer of takes: any readable clip in, the same format out, same frame times.

:func:`transfer_clip` finds the model's controls among the clip's columns (exact names first,
then the rig's spelling-independent match, so a Live Link Face ``JawOpen`` feeds a model's
``jawOpen``), runs the generator over the whole take in one pass (the GRU takes any length),
and writes the result back into those columns only: every other column (head rotation, eye
rotation, controls the model does not know) and the format's extras (timecodes) pass
through untouched. Rows meet the model's frames by the time model of
:mod:`facts.toolkit.frame_grid`, the one ``facts live`` follows: each row on the model frame
nearest its time (timecodes, a time column, or ``i / fps``), frames in between linear between
rows, each row's output read on its own frame, a gap over ``reset_after`` seconds run from a
fresh state; so a drifting clock, dropped frames and a 30 Hz take give what the relay gives.
Only a take more than 1% faster than the model is resampled at its rows' real times to the
model's rate and back. Frames where tracking was
lost are filled by the ``lost`` policy for the network's input (:mod:`facts.toolkit.lost`)
and written back as lost rows by the Live Link Face and CSV writers, which also keep every
byte of the columns the model does not change.

:func:`on_performer_run` runs the model relative to a performer's reference take (``--reference``).

:func:`reference_style` gives a reference take's style (``--reference-style``, by default emotion=neutral).

:func:`style_code` builds the code: axes named in the target take the target label, the
others keep the source label; ``strength`` blends ``(1 - s) * source + s * target``, so 0 is
the source's own code (the generator's reconstruction of the take) and 1 the full target.

Raises :class:`~facts.toolkit.errors.FactsError`: controls the take lacks (all listed), an
unknown style axis or label (the known ones listed), a strength outside 0..1, statistics of other
controls than the model's.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from facts.datasets.styles import encode
from facts.statistics.closure import ClosureKeeping
from facts.statistics.fit import StyleStatistics
from facts.statistics.methods import transfer_by_statistics
from facts.statistics.performer import Performer
from facts.toolkit.clip import Clip
from facts.toolkit.curve_resample import resample_curves, resample_values, rows_uniform, sample_at
from facts.toolkit.errors import FactsError
from facts.toolkit.formats import detect_format, read_clip, write_clip
from facts.toolkit.frame_grid import DEFAULT_RESET_AFTER, clip_ticks, needs_resampling, run_on_grid
from facts.toolkit.lost import DEFAULT_POLICY
from facts.toolkit.rigs import control_key

from .backends import Generator

CLIP_SUFFIXES = (".csv", ".tsv", ".txt", ".json", ".npz")


def parse_style(text: str, option: str = "--style") -> dict[str, str]:
    """``"emotion=happy,actor=B"`` -> ``{"emotion": "happy", "actor": "B"}``."""
    out: dict[str, str] = {}
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        axis, sep, label = part.partition("=")
        if not sep or not axis.strip() or not label.strip():
            raise FactsError(f"{option} {text!r}: expected axis=label[,axis=label...], e.g. emotion=happy")
        out[axis.strip()] = label.strip()
    if not out:
        raise FactsError(f"{option} is empty: expected axis=label[,axis=label...], e.g. emotion=happy")
    return out


def reference_style(text: str | None, axes: Sequence[tuple[str, Sequence[str]]]) -> dict[str, str]:
    """The style of a ``--reference`` take: ``--reference-style`` ``text`` parsed, or by default
    ``emotion=neutral`` when ``axes`` (``(axis, labels)``) have that label."""
    if text is not None:
        return parse_style(text, "--reference-style")
    if "neutral" in dict(axes).get("emotion", ()):
        return {"emotion": "neutral"}
    raise FactsError("--reference needs --reference-style (the reference take's style, e.g. emotion=calm)")


def style_code(
    gen: Generator, target: Mapping[str, str], source: Mapping[str, str] | None = None, strength: float = 1.0
) -> np.ndarray:
    """The float32 ``[C]`` style code for ``target`` (see the module doc); for a generator that reads
    the take's own style too, ``[2C]``: the source's code, then the (blended) target's."""
    if not 0.0 <= strength <= 1.0:
        raise FactsError(f"--strength must be between 0 and 1, got {strength:g}")
    axes = gen.style_axes
    names = [n for n, _ in axes]
    for axis in list(target) + list(source or {}):
        if axis not in names:
            raise FactsError(f"unknown style axis {axis!r}; this model's axes: {', '.join(names)}")
    full = {**(source or {}), **target}
    missing = [n for n in names if n not in full]
    if missing:
        labels = dict(axes)[missing[0]]
        raise FactsError(f"no label for style axis {missing[0]!r}: give --style or --from "
                         f"{missing[0]}=LABEL (known: {', '.join(labels)})")
    code = encode(full, axes)
    lacking = [n for n in names if n not in (source or {})]
    if lacking and (strength < 1.0 or gen.needs_source):
        why = ("this model reads the take's own style too (it starts from the statistics' transfer)"
               if gen.needs_source else "--strength below 1 blends from the source style")
        raise FactsError(f"{why}: give --from {lacking[0]}=LABEL (known: {', '.join(dict(axes)[lacking[0]])})")
    if strength < 1.0:
        code = (1.0 - strength) * encode(dict(source or {}), axes) + strength * code
    if gen.needs_source:
        code = np.concatenate([encode(dict(source or {}), axes), code])
    return code.astype(np.float32)


def model_columns(clip: Clip, gen: Generator | Sequence[str]) -> list[int]:
    """Index in ``clip`` of each of the model's controls (a generator's, or a list); all missing ones listed if any."""
    exact = {n: i for i, n in enumerate(clip.names)}
    keyed: dict[str, int] = {}
    for i, n in enumerate(clip.names):
        keyed.setdefault(control_key(n), i)
    cols, missing = [], []
    for c in (gen.controls if isinstance(gen, Generator) else gen):
        i = exact.get(c, keyed.get(control_key(c)))
        if i is None:
            missing.append(c)
        else:
            cols.append(i)
    if missing:
        shown = ", ".join(missing[:12]) + (f" ... ({len(missing)} in all)" if len(missing) > 12 else "")
        raise FactsError(f"{clip.source or '<clip>'}: the take lacks controls the model needs: {shown}")
    return cols


def transfer_clip(clip: Clip, gen: Generator, code: np.ndarray, reset_after: float = DEFAULT_RESET_AFTER) -> Clip:
    """The clip with the model's controls replaced by their transferred values (see the module doc)."""
    return run_on_clip(clip, gen.controls, gen.fps, _frames_run(gen, code), reset_after)


def _frames_run(gen: Generator, code: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    style = code[None].astype(np.float32)
    return lambda frames: gen.run(frames[None], style)[0]


def on_performer_run(
    gen: Generator,
    code: np.ndarray,
    performer: Performer,
    source: Mapping[str, str] | None,
    target: Mapping[str, str],
    strength: float = 1.0,
) -> Callable[[np.ndarray], np.ndarray]:
    """The model's run over frames ``[T, N]`` relative to ``performer``'s face (:mod:`facts.statistics.performer`):
    for a generator on the statistics, moment matching with the reference plus what G adds to it."""
    if tuple(performer.stats.controls) != tuple(gen.controls):
        raise FactsError("the statistics are of other controls than the model's: give the statistics of "
                         "the model's own dataset (facts fit-statistics DATASET)")
    run = _frames_run(gen, code)
    if not gen.needs_source:
        return lambda frames: performer.run(frames, run)
    own = dict(source or {})
    closures = ClosureKeeping.from_json(gen.closures)
    return lambda frames: performer.run_on_statistics(frames, run, own, {**own, **target}, strength, closures)


def run_on_clip(
    clip: Clip,
    controls: Sequence[str],
    fps: float,
    run: Callable[[np.ndarray], np.ndarray],
    reset_after: float = DEFAULT_RESET_AFTER,
) -> Clip:
    """The clip with ``controls`` replaced by ``run`` of them (frames ``[T, N]`` at ``fps`` in, the same out),
    rows meeting the frames by the time model of the module doc."""
    cols = model_columns(clip, controls)
    x = clip.values[:, cols]
    if needs_resampling(clip.fps, fps):
        uniform = rows_uniform(clip)
        y = run(resample_values(x, clip, fps))
        y = resample_curves(y, fps, clip.fps, n_out=clip.n_frames) if uniform else sample_at(y, fps, clip.row_times())
    else:
        y = run_on_grid(x, clip_ticks(clip), fps, run, reset_after)
    values = clip.values.copy()
    values[:, cols] = y
    return clip.replace(values=values)


def transfer_file(
    src: Path,
    dst: Path,
    gen: Generator,
    target: Mapping[str, str],
    source: Mapping[str, str] | None = None,
    strength: float = 1.0,
    format: str | None = None,
    lost: str = DEFAULT_POLICY,
    reset_after: float = DEFAULT_RESET_AFTER,
    performer: Performer | None = None,
) -> Path:
    """Read ``src`` (format detected; lost frames filled by ``lost``), transfer it (gaps over
    ``reset_after`` seconds from a fresh state), and write ``dst`` in ``src``'s format or, when
    given, in the output ``format``. With a ``performer`` (a reference take's,
    :mod:`facts.statistics.performer`) the model runs on the take moved onto the training performers' face."""
    clip = read_clip(src, lost=lost)
    code = style_code(gen, target, source, strength)
    if performer is None:
        return write_like(transfer_clip(clip, gen, code, reset_after), src, dst, format)
    run = on_performer_run(gen, code, performer, source, target, strength)
    return write_like(run_on_clip(clip, gen.controls, gen.fps, run, reset_after), src, dst, format)


def write_like(out: Clip, src: Path, dst: Path, format: str | None = None) -> Path:
    """Write transferred clip ``out`` of take ``src`` to ``dst``, in ``src``'s format unless ``format`` is given."""
    if Path(dst).resolve() == Path(src).resolve():
        raise FactsError(f"{dst}: refusing to overwrite the input take")
    fmt = format or (detect_format(src) if Path(dst).suffix.lower() == Path(src).suffix.lower() else None)
    return write_clip(out, dst, format=fmt)


def statistics_file(
    src: Path,
    dst: Path,
    stats: StyleStatistics,
    method: str,
    target: Mapping[str, str],
    source: Mapping[str, str] | None,
    strength: float = 1.0,
    format: str | None = None,
    lost: str = DEFAULT_POLICY,
    reference: np.ndarray | None = None,
    reference_style: Mapping[str, str] | None = None,
    reset_after: float = DEFAULT_RESET_AFTER,
    closures: bool | ClosureKeeping = True,
) -> Path:
    """:func:`transfer_file` by a statistical method (:mod:`facts.statistics.methods`) instead of a model.

    The take's own style ``source`` is needed (statistics cannot recognise it); axes it leaves out
    are pooled over. A ``reference`` (frames of the statistics' controls) moves the take relative to
    its performer's own face. ``closures``: as :func:`~facts.statistics.methods.transfer_by_statistics`
    takes it (True: a share per frame; a :class:`~facts.statistics.closure.ClosureKeeping`: its way).
    """
    if not source:
        raise FactsError(f"{src}: the statistics need the take's own style: give --from (e.g. emotion=neutral), "
                         "or a manifest with style columns")
    if not 0.0 <= strength <= 1.0:
        raise FactsError(f"--strength must be between 0 and 1, got {strength:g}")
    src_style = dict(source)
    clip = read_clip(src, lost=lost)

    def run(frames: np.ndarray) -> np.ndarray:
        return transfer_by_statistics(frames, stats, src_style, {**src_style, **target}, method, reference,
                                      reference_style, strength, closures)

    return write_like(run_on_clip(clip, stats.controls, stats.fps, run, reset_after), src, dst, format)
