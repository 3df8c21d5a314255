"""A blendshape face mesh: a neutral OBJ plus one target OBJ per rig control.

:class:`BlendshapeMesh` loads a folder holding ``Neutral.obj`` and one OBJ per blendshape
(``jawOpen.obj``, ``mouthClose.obj`` ...; the file stem is the control name), all with the
neutral's vertex order. It stores per-target deltas (target - neutral) and poses the face for
whole clips in one matrix product: ``vertices = neutral + weights @ deltas``. Control names
match targets case-insensitively, so Live Link Face's ``JawOpen`` drives ``jawOpen``.

:meth:`BlendshapeMesh.midline_lip_gap` measures how far apart the lips are on the face's
midline, the quantity the synthetic corpus and the evaluator use to judge bilabial closure
(closed: under 3 mm; open vowels: over 8 mm, in the mesh's units, metres for the bundled mesh).

Raises :class:`~facts.toolkit.errors.FactsError` for a missing folder or a folder without a
neutral mesh, and :class:`~facts.toolkit.errors.FormatError` naming the file for an OBJ that
cannot be read or whose vertex count differs from the neutral's.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from os import PathLike
from pathlib import Path

import numpy as np

from facts.toolkit.arkit import ARKIT_52
from facts.toolkit.clip import Clip
from facts.toolkit.errors import FactsError, FormatError

#: Shapes that open the mouth, tried in order to find the lips (see :meth:`BlendshapeMesh.lip_pair`).
OPENING_SHAPES: tuple[tuple[str, ...], ...] = (("jawOpen",), ("mouthLowerDownLeft", "mouthLowerDownRight"))


def _load_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices [V,3] float64 and triangles [F,3] int64 of one OBJ, in the file's order."""
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh", process=False, maintain_order=True)
    except Exception as e:  # trimesh raises many kinds for a broken file
        raise FormatError(path, f"cannot read as an OBJ mesh ({e})") from e
    vertices = np.asarray(getattr(mesh, "vertices", ()), dtype=np.float64)
    faces = np.asarray(getattr(mesh, "faces", ()), dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[0] == 0:
        raise FormatError(path, "the OBJ has no vertices")
    return vertices, faces


def _find_neutral(folder: Path, neutral: str) -> Path:
    """``folder/neutral``, or the one immediate subfolder's copy (the bundled mesh nests one level)."""
    if not folder.is_dir():
        raise FactsError(
            f"{folder}: mesh folder not found (expected a folder with {neutral} and one OBJ per blendshape)"
        )
    direct = folder / neutral
    if direct.is_file():
        return direct
    nested = sorted(p / neutral for p in folder.iterdir() if p.is_dir() and (p / neutral).is_file())
    if len(nested) == 1:
        return nested[0]
    if not nested:
        raise FactsError(
            f"{folder}: no {neutral} here or in a subfolder (a mesh folder holds {neutral} plus one OBJ per blendshape)"
        )
    raise FactsError(
        f"{folder}: {neutral} found in several subfolders ({', '.join(str(p.parent) for p in nested)}); point at one"
    )


def _target_order(stems: list[str]) -> list[str]:
    """ARKit's canonical names in ARKit order first, then the rest alphabetically."""
    rank = {name.casefold(): i for i, name in enumerate(ARKIT_52)}
    return sorted(stems, key=lambda s: (rank.get(s.casefold(), len(rank)), s.casefold()))


@dataclass(frozen=True)
class ControlMatch:
    """How a clip's control names map onto a mesh's blendshape targets.

    ``columns[k]`` is the clip column driving target ``k`` (-1: none, held at 0); ``ignored``
    lists clip controls without a target and ``missing`` targets without a control.
    """

    columns: np.ndarray
    ignored: tuple[str, ...]
    missing: tuple[str, ...]

    @property
    def n_matched(self) -> int:
        """Number of targets driven by some clip column."""
        return int((self.columns >= 0).sum())

    def note(self, limit: int = 8) -> str:
        """One line naming the ignored controls (up to ``limit``), or ``""`` when none are."""
        if not self.ignored:
            return ""
        shown = ", ".join(self.ignored[:limit]) + (
            f" ... (+{len(self.ignored) - limit})" if len(self.ignored) > limit else ""
        )
        return f"{len(self.ignored)} controls have no blendshape in the mesh and are ignored: {shown}"


def default_mesh_dir() -> Path:
    """The bundled ARKit face mesh (``samples/meshes/arkit-said`` beside the installed package)."""
    import facts

    return Path(facts.__file__).resolve().parent / "samples" / "meshes" / "arkit-said"


class BlendshapeMesh:
    """A neutral face and per-target vertex deltas; pose it with :meth:`apply`.

    ``neutral`` is float32 [V,3], ``faces`` int64 [F,3] (triangles of the neutral OBJ),
    ``deltas`` float32 [K,V,3] in the order of ``names`` (one per target OBJ).
    """

    def __init__(
        self,
        names: tuple[str, ...],
        neutral: np.ndarray,
        faces: np.ndarray,
        deltas: np.ndarray,
        source: Path | None = None,
    ) -> None:
        neutral = np.ascontiguousarray(neutral, dtype=np.float32)
        deltas = np.ascontiguousarray(deltas, dtype=np.float32)
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        if neutral.ndim != 2 or neutral.shape[1] != 3:
            raise ValueError(f"neutral must be [V,3], got {neutral.shape}")
        if deltas.shape != (len(names), *neutral.shape):
            raise ValueError(f"deltas must be [{len(names)},{neutral.shape[0]},3], got {deltas.shape}")
        if (
            faces.ndim != 2
            or faces.shape[1] != 3
            or (faces.size and (faces.min() < 0 or faces.max() >= neutral.shape[0]))
        ):
            raise ValueError("faces must be [F,3] indices into the vertices")
        self.names = tuple(names)
        self.neutral = neutral
        self.faces = faces
        self.deltas = deltas
        self.source = source
        self._by_key = {n.casefold(): k for k, n in enumerate(self.names)}
        if len(self._by_key) != len(self.names):
            raise ValueError("target names must differ other than by case")

    @classmethod
    def load(cls, folder: str | PathLike[str], neutral: str = "Neutral.obj") -> "BlendshapeMesh":
        """Load ``folder/neutral`` and every other ``*.obj`` beside it as a target named by its stem.

        If ``folder`` has no ``neutral`` but exactly one subfolder does, that subfolder is used
        (so the bundled ``samples/meshes/arkit-said`` works as given).
        """
        neutral_path = _find_neutral(Path(folder), neutral)
        base, faces = _load_obj(neutral_path)
        if faces.ndim != 2 or faces.shape[0] == 0:
            raise FormatError(neutral_path, "the neutral OBJ has no triangles")
        stems: dict[str, Path] = {}
        for path in sorted(neutral_path.parent.glob("*.obj")):
            if path == neutral_path:
                continue
            clash = next((s for s in stems if s.casefold() == path.stem.casefold()), None)
            if clash is not None:
                raise FormatError(
                    path, f"target name clashes with {stems[clash].name} (names match case-insensitively)"
                )
            stems[path.stem] = path
        if not stems:
            raise FactsError(f"{neutral_path.parent}: no blendshape target OBJs beside {neutral_path.name}")
        names = _target_order(list(stems))
        deltas = np.empty((len(names), *base.shape), dtype=np.float32)
        for k, name in enumerate(names):
            vertices, _ = _load_obj(stems[name])
            if vertices.shape != base.shape:
                raise FormatError(
                    stems[name],
                    f"{vertices.shape[0]} vertices but {neutral_path.name} has {base.shape[0]}; "
                    "targets must share the neutral's vertex order",
                )
            deltas[k] = vertices - base
        return cls(tuple(names), base, faces, deltas, source=neutral_path.parent)

    @property
    def n_vertices(self) -> int:
        """Number of vertices V."""
        return int(self.neutral.shape[0])

    def match(self, names: tuple[str, ...] | list[str]) -> ControlMatch:
        """Map control ``names`` onto targets, case-insensitively."""
        columns = np.full(len(self.names), -1, dtype=np.int64)
        ignored = []
        for i, name in enumerate(names):
            k = self._by_key.get(name.casefold())
            if k is None or columns[k] >= 0:
                ignored.append(name)
            else:
                columns[k] = i
        missing = tuple(self.names[k] for k in np.flatnonzero(columns < 0))
        return ControlMatch(columns, tuple(ignored), missing)

    def target_weights(
        self, weights: np.ndarray, names: tuple[str, ...] | list[str], source: object = None
    ) -> np.ndarray:
        """Per-target weights [frames, K] from control ``weights`` [frames, len(names)].

        Targets without a control get 0. Raises :class:`FactsError` listing the expected names
        when no control matches a target (``source`` names the input in that message).
        """
        weights = np.asarray(weights, dtype=np.float32)
        if weights.ndim != 2 or weights.shape[1] != len(names):
            raise ValueError(f"weights must be [frames, {len(names)}], got {weights.shape}")
        m = self.match(names)
        if m.n_matched == 0:
            where = f"{source}: " if source is not None else ""
            raise FactsError(
                f"{where}none of its {len(names)} controls matches a blendshape of the mesh "
                f"{self.source or ''}; expected names (any case): {', '.join(self.names)}"
            )
        out = np.zeros((weights.shape[0], len(self.names)), dtype=np.float32)
        driven = m.columns >= 0
        out[:, driven] = weights[:, m.columns[driven]]
        return out

    def apply(self, weights: np.ndarray, names: tuple[str, ...] | list[str], source: object = None) -> np.ndarray:
        """Posed vertices [frames, V, 3] for control ``weights`` [frames, len(names)].

        ``neutral + W @ deltas`` as one matrix product; controls without a target are ignored
        (see :meth:`match` for which) and targets without a control stay at 0.
        """
        w = self.target_weights(weights, names, source)
        flat = w @ self.deltas.reshape(len(self.names), -1)
        return flat.reshape(w.shape[0], *self.neutral.shape) + self.neutral

    def apply_clip(self, clip: Clip) -> np.ndarray:
        """:meth:`apply` on a clip's values and names."""
        return self.apply(clip.values, clip.names, clip.source)

    @cached_property
    def lip_pair(self) -> tuple[int, int, np.ndarray]:
        """``(upper, lower, direction)``: the inner-lip vertices on the midline and the opening axis.

        Derived from geometry, not fixed indices, so any mesh with the ARKit opening shapes
        works. Midline vertices are those within 0.5% of the face's width of its centre plane
        (x between the extremes; widened to 1, 2, 5% if that finds fewer than two). The mouth is
        opened with ``jawOpen`` (else ``mouthLowerDownLeft + mouthLowerDownRight``); pairs of
        midline vertices whose distance grows by at least half the largest growth straddle the
        mouth opening, and of those the pair closest together at rest is the inner lip line.
        The vertex that moves further when opening is the lower lip. ``direction`` is the unit
        vector from lower to upper lip in the opened pose.
        """
        opening = None
        for combo in OPENING_SHAPES:
            ks = [self._by_key.get(n.casefold()) for n in combo]
            if all(k is not None for k in ks):
                opening = self.deltas[ks].sum(axis=0).astype(np.float64)
                break
        if opening is None:
            raise FactsError(
                f"{self.source or 'mesh'}: cannot locate the lips: "
                "the mesh needs a jawOpen (or mouthLowerDownLeft/Right) target"
            )
        v = self.neutral.astype(np.float64)
        x = v[:, 0]
        centre, width = (x.max() + x.min()) / 2, x.max() - x.min()
        mid = np.array([], dtype=np.int64)
        for frac in (0.005, 0.01, 0.02, 0.05):
            mid = np.flatnonzero(np.abs(x - centre) <= frac * width)
            if len(mid) >= 2:
                break
        if len(mid) < 2:
            raise FactsError(f"{self.source or 'mesh'}: cannot locate the lips: no vertices on the face's midline")
        rest = v[mid]
        opened = rest + opening[mid]
        d_rest = np.linalg.norm(rest[:, None] - rest[None], axis=-1)
        growth = np.linalg.norm(opened[:, None] - opened[None], axis=-1) - d_rest
        straddle = growth >= 0.5 * growth.max()
        if growth.max() <= 0:
            raise FactsError(
                f"{self.source or 'mesh'}: cannot locate the lips: the opening shape does not move the midline"
            )
        a, b = np.unravel_index(np.argmin(np.where(straddle, d_rest, np.inf)), d_rest.shape)
        a, b = int(mid[a]), int(mid[b])
        upper, lower = (a, b) if np.linalg.norm(opening[a]) < np.linalg.norm(opening[b]) else (b, a)
        axis = (v[upper] + opening[upper]) - (v[lower] + opening[lower])
        return upper, lower, axis / np.linalg.norm(axis)

    def midline_lip_gap(self, vertices: np.ndarray) -> np.ndarray:
        """Lip gap per frame [frames] (mesh units; metres for the bundled mesh).

        The inner upper lip's offset from the inner lower lip (:attr:`lip_pair`) along the
        opening axis, clamped at 0: lips that touch or press through each other read 0.
        ``vertices`` is [frames, V, 3] (or one [V, 3] pose, giving one value).
        """
        vertices = np.asarray(vertices)
        upper, lower, axis = self.lip_pair
        sep = vertices[..., upper, :].astype(np.float64) - vertices[..., lower, :]
        return np.maximum(sep @ axis, 0.0)
