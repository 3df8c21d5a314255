"""The :class:`Clip`: one take of rig-control animation, the unit every stage passes on.

A clip is float32 ``values[frames, controls]`` with unique control names, a frame rate, an
optional start timecode and the file it came from. Readers build clips through
:func:`Clip.__init__`, which validates them (:func:`validate`) and raises
:class:`~facts.toolkit.errors.FormatError` naming the file, frame and column of the first
problem: NaN or infinity, duplicate or empty names, zero frames, a frame rate that is not
above 0 and at most :data:`facts.toolkit.limits.MAX_FPS`.
Format-specific details a writer needs for an exact round trip (Live Link Face per-row
timecodes, for instance) travel in ``extras``; so do each row's real time
(:data:`ROW_TIMES_KEY`, seconds from the first row, when the file gives times) and the mask of
frames where tracking was lost (:mod:`facts.toolkit.lost`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import limits
from .errors import FormatError

#: ``extras`` key of float64 ``[frames]`` row times in seconds from the first row, from the file.
ROW_TIMES_KEY = "row_times"


def validate(values: np.ndarray, names: tuple[str, ...], fps: float, source: Path | None) -> None:
    """Check a clip's parts; raise :class:`FormatError` naming frame and column of a problem."""
    if values.ndim != 2:
        raise FormatError(source, f"values must be [frames, controls], got shape {values.shape}")
    if values.shape[0] == 0:
        raise FormatError(source, "the clip has zero frames")
    if values.shape[1] != len(names):
        raise FormatError(source, f"{values.shape[1]} value columns but {len(names)} control names")
    seen: dict[str, int] = {}
    for i, name in enumerate(names):
        if not isinstance(name, str) or not name.strip():
            raise FormatError(source, "empty control name", column=i)
        if name in seen:
            raise FormatError(source, f"duplicate control name (also column {seen[name]})", column=name)
        seen[name] = i
    if not (np.isfinite(fps) and 0 < fps <= limits.MAX_FPS):
        raise FormatError(source, f"frame rate must be a positive number of at most {limits.MAX_FPS:g} fps, "
                          f"got {fps!r}")
    bad = ~np.isfinite(values)
    if bad.any():
        frame, col = (int(v) for v in np.argwhere(bad)[0])
        kind = "NaN" if np.isnan(values[frame, col]) else "infinite value"
        raise FormatError(source, f"{kind} ({int(bad.sum())} bad cells in all)", frame=frame, column=names[col])


@dataclass(frozen=True, eq=False)
class Clip:
    """A take: ``values[frames, controls]`` (float32), control ``names``, ``fps``.

    ``start_timecode`` is the first frame's timecode as written by the source (``None`` if it
    had none); ``source`` the file read; ``extras`` format-specific data for exact rewriting.
    """

    values: np.ndarray
    names: tuple[str, ...]
    fps: float
    start_timecode: str | None = None
    source: Path | None = None
    extras: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        with np.errstate(over="ignore"):  # too large for float32: validate() names the frame
            values = np.ascontiguousarray(self.values, dtype=np.float32)
        names = tuple(self.names)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "fps", float(self.fps))
        if self.source is not None:
            object.__setattr__(self, "source", Path(self.source))
        validate(values, names, self.fps, self.source)

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return int(self.values.shape[0])

    @property
    def n_controls(self) -> int:
        """Number of controls (columns)."""
        return int(self.values.shape[1])

    @property
    def duration(self) -> float:
        """Duration in seconds: frames / fps (each frame lasts 1/fps)."""
        return self.n_frames / self.fps

    def frame_times(self) -> np.ndarray:
        """Time of each frame in seconds from the first frame: ``i / fps`` (float64)."""
        return np.arange(self.n_frames, dtype=np.float64) / self.fps

    def row_times(self) -> np.ndarray:
        """Each row's time in seconds from the first: the file's own times when it gave them
        (timecodes, a time column), else :meth:`frame_times`."""
        times = self.extras.get(ROW_TIMES_KEY)
        if times is None or len(times) != self.n_frames:
            return self.frame_times()
        return np.asarray(times, np.float64)

    def index(self, name: str) -> int:
        """Column index of control ``name``; :class:`KeyError` if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(name) from None

    def column(self, name: str) -> np.ndarray:
        """The values of one control over time."""
        return self.values[:, self.index(name)]

    def replace(self, **changes: Any) -> "Clip":
        """A copy with some fields changed (validated again)."""
        fields = {
            "values": self.values,
            "names": self.names,
            "fps": self.fps,
            "start_timecode": self.start_timecode,
            "source": self.source,
            "extras": dict(self.extras),
        }
        fields.update(changes)
        return Clip(**fields)
