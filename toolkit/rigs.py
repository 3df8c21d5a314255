"""Rig profiles: which controls a face rig has, how other files spell them, and their groups.

A :class:`RigProfile` lists a rig's controls in a fixed order, their neutral values, their
usual value range and named *groups* of controls. Profiles:

- ``arkit``: Apple's 52 blendshapes (:data:`facts.toolkit.arkit.ARKIT_52`). Matching ignores
  case, underscores and the spelling of the side, so ``mouthSmileLeft``, ``MouthSmileLeft``
  and ``mouthSmile_L`` are the same control. Live Link Face's head and eye rotations
  (``HeadYaw`` ...) are known *extra* columns: not shapes, but not unknown either.
- ``metahuman``: the 250 ``CTRL_expressions_*`` controls of Epic's MetaHuman face (matched with
  or without that prefix).
- any other rig: :func:`custom_rig` makes a profile from a clip's own column names.

Groups, by keyword (:func:`classify_control`): ``jaw``, ``lips`` (mouth and lip shapes),
``tongue`` (tongue and teeth), ``brows``, ``eyes``, ``cheeks``, ``nose``, ``head`` (head and
neck; empty for ARKit-52), ``other``; ``mouth`` = lips + jaw + tongue, the set the
mouth loss and the lip-sync metrics use; and ``speech``, the mouth without the lip shapes that
carry an expression (smile, frown, dimple, stretch, press, corner, the whole mouth moved sideways
or up and down). Every group is in profile order.

Offers :func:`control_key`, :func:`classify_control`, :class:`RigProfile`, :class:`RigMatch`,
:func:`get_rig`, :func:`detect_rig`, :func:`custom_rig`, :data:`RIG_NAMES`. Raises
:class:`~facts.toolkit.errors.FactsError` for an unknown rig name or a missing control.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib import resources

import numpy as np

from .arkit import ARKIT_52, LIVE_LINK_FACE_ROTATIONS
from .clip import Clip
from .errors import FactsError

MH_PREFIX = "CTRL_expressions_"
GROUPS: tuple[str, ...] = ("jaw", "lips", "tongue", "mouth", "speech", "brows", "eyes", "cheeks", "nose", "head",
                           "other")
#: Lip shapes that carry an expression rather than articulate speech: the mouth's smile, frown,
#: dimple, stretch, press and corner shapes, and the whole mouth moved sideways or up and down.
_EXPRESSION_SHAPE = re.compile(r"smile|frown|dimple|stretch|(?<!de)press|corner|^mouth(left|right|up|down)$")
_RULES: tuple[tuple[str, re.Pattern[str]], ...] = tuple(
    (g, re.compile(p))
    for g, p in (
        ("tongue", r"tongue|teeth|tooth"),
        ("jaw", r"jaw"),
        ("cheeks", r"cheek"),
        ("nose", r"nose|nostril|sneer|nasal"),
        ("brows", r"brow"),
        ("eyes", r"eye|lid|lash|blink|pupil|squint"),
        ("head", r"head|neck"),
        ("lips", r"mouth|lip|chin|smile|frown|pucker|funnel|dimple"),
    )
)
_WORD_SIDE = re.compile(r"(?i)^(.+?)[_\-\s]?(left|right)$")
_SEP_SIDE = re.compile(r"^(.+?)[_\-\s]([LRlr])$")
_CAP_SIDE = re.compile(r"^(.*[A-Za-z0-9])([LR])$")


def control_key(name: str) -> str:
    """A spelling-independent key: ``MouthSmileLeft``, ``mouthSmile_L`` -> ``mouthsmile_left``.

    Drops Maya-style namespaces (``face:``, ``a|b``) and the ``CTRL_expressions_`` prefix,
    reads a side from ``Left``/``Right``, ``_L``/``_R`` or a capital ``L``/``R`` suffix, and
    ignores case, underscores, hyphens and spaces.
    """
    s = re.split(r"[:|]", name.strip())[-1]
    if s.lower().startswith(MH_PREFIX.lower()):
        s = s[len(MH_PREFIX):]
    side = ""
    m = _WORD_SIDE.match(s)
    if m:
        s, side = m.group(1), m.group(2).lower()
    else:
        m = _SEP_SIDE.match(s) or _CAP_SIDE.match(s)
        if m:
            s, side = m.group(1), "left" if m.group(2) in "Ll" else "right"
    return re.sub(r"[_\-\s]", "", s).lower() + (f"_{side}" if side else "")


def classify_control(name: str) -> str:
    """The group a control belongs to, by keyword (``other`` when none fits)."""
    low = _bare(name)
    for group, pattern in _RULES:
        if pattern.search(low):
            return group
    return "other"


def _groups_for(controls: Sequence[str]) -> dict[str, tuple[str, ...]]:
    kinds = [classify_control(c) for c in controls]
    groups = {g: tuple(c for c, k in zip(controls, kinds) if k == g) for g in GROUPS if g != "mouth"}
    groups["mouth"] = tuple(c for c, k in zip(controls, kinds) if k in ("lips", "jaw", "tongue"))
    groups["speech"] = tuple(c for c, k in zip(controls, kinds) if k in ("jaw", "tongue")
                             or (k == "lips" and not _EXPRESSION_SHAPE.search(re.sub(r"[_\-\s]", "", _bare(c)))))
    return {g: groups[g] for g in GROUPS}


def _bare(name: str) -> str:
    """``name`` without a namespace or the MetaHuman prefix, lower case."""
    low = re.split(r"[:|]", name)[-1].lower()
    return low[len(MH_PREFIX):] if low.startswith(MH_PREFIX.lower()) else low


@dataclass(frozen=True, eq=False)
class RigMatch:
    """How a list of column names lines up with a profile.

    ``mapping`` is canonical control -> source column; ``missing`` the profile's controls
    not found; ``unknown`` source columns that are neither controls nor known extras;
    ``extra`` known non-control columns (Live Link Face's head and eye rotations).
    """

    profile: "RigProfile"
    mapping: dict[str, str]
    missing: tuple[str, ...]
    unknown: tuple[str, ...]
    extra: tuple[str, ...] = ()

    @property
    def coverage(self) -> float:
        """Fraction of the profile's controls found."""
        return len(self.mapping) / len(self.profile.controls) if self.profile.controls else 1.0

    @property
    def complete(self) -> bool:
        """Every control found and nothing unknown."""
        return not self.missing and not self.unknown


@dataclass(frozen=True, eq=False)
class RigProfile:
    """A rig: ordered ``controls``, ``groups`` of them, ``neutral`` values (float32 [N]),
    the usual ``value_range`` (None when unknown) and ``extra_known`` non-control columns.
    ``exact_names`` matches names exactly instead of by :func:`control_key` (custom rigs,
    whose names may differ only in spelling)."""

    name: str
    controls: tuple[str, ...]
    groups: Mapping[str, tuple[str, ...]]
    neutral: np.ndarray
    value_range: tuple[float, float] | None = (0.0, 1.0)
    extra_known: tuple[str, ...] = ()
    description: str = ""
    exact_names: bool = False
    _keys: dict[str, str] = field(init=False, repr=False)
    _extra_keys: frozenset[str] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "controls", tuple(self.controls))
        object.__setattr__(self, "neutral", np.asarray(self.neutral, dtype=np.float32))
        if self.neutral.shape != (len(self.controls),):
            raise ValueError(f"rig {self.name}: neutral must have {len(self.controls)} values")
        keys: dict[str, str] = {}
        for c in self.controls:
            k = self._key(c)
            if k in keys:
                raise ValueError(f"rig {self.name}: {c!r} and {keys[k]!r} are spelled alike")
            keys[k] = c
        object.__setattr__(self, "_keys", keys)
        object.__setattr__(self, "_extra_keys", frozenset(self._key(e) for e in self.extra_known))

    def _key(self, name: str) -> str:
        return name if self.exact_names else control_key(name)

    def match(self, names: Sequence[str]) -> RigMatch:
        """Line ``names`` up with this profile (first spelling wins if two match one control)."""
        mapping: dict[str, str] = {}
        unknown: list[str] = []
        extra: list[str] = []
        for n in names:
            k = self._key(n)
            canon = self._keys.get(k)
            if canon is not None and canon not in mapping:
                mapping[canon] = n
            elif canon is None and k in self._extra_keys:
                extra.append(n)
            else:
                unknown.append(n)
        ordered = {c: mapping[c] for c in self.controls if c in mapping}
        missing = tuple(c for c in self.controls if c not in mapping)
        return RigMatch(self, ordered, missing, tuple(unknown), tuple(extra))

    def group_indices(self, group: str) -> np.ndarray:
        """Indices (into ``controls``) of a group's controls, int64."""
        if group not in self.groups:
            raise FactsError(f"rig {self.name} has no group {group!r} (groups: {', '.join(self.groups)})")
        pos = {c: i for i, c in enumerate(self.controls)}
        return np.array([pos[c] for c in self.groups[group]], dtype=np.int64)

    def select(self, clip: Clip, fill_missing: bool | None = None) -> Clip:
        """A clip with exactly this profile's controls, in profile order, canonical names.

        A missing control raises :class:`FactsError` naming it, or, with ``fill_missing``,
        is filled with its neutral value. Other columns are dropped; ``extras`` are kept.
        """
        m = self.match(clip.names)
        if m.missing and not fill_missing:
            more = f" (and {len(m.missing) - 1} more)" if len(m.missing) > 1 else ""
            raise FactsError(f"{clip.source or '<clip>'}: rig {self.name} control {m.missing[0]!r} is missing{more}; "
                             "fill it with neutral (--fill-missing) or pick another rig")
        values = np.empty((clip.n_frames, len(self.controls)), dtype=np.float32)
        for j, c in enumerate(self.controls):
            values[:, j] = clip.column(m.mapping[c]) if c in m.mapping else self.neutral[j]
        return clip.replace(values=values, names=self.controls)


def custom_rig(names: Sequence[str], name: str = "custom") -> RigProfile:
    """A profile of a clip's own columns (neutral 0, range unknown, groups by keyword)."""
    names = tuple(names)
    return RigProfile(name, names, _groups_for(names), np.zeros(len(names), np.float32), None, (),
                      "the clip's own controls", exact_names=True)


@cache
def _arkit() -> RigProfile:
    return RigProfile("arkit", ARKIT_52, _groups_for(ARKIT_52), np.zeros(52, np.float32), (0.0, 1.0),
                      LIVE_LINK_FACE_ROTATIONS, "Apple ARKit 52 blendshapes (Live Link Face)")


@cache
def _metahuman() -> RigProfile:
    text = resources.files("facts.toolkit").joinpath("data/derived_metahuman_curve_names.txt").read_text("utf-8")
    controls = tuple(n.strip() for n in text.splitlines() if n.strip().startswith(MH_PREFIX))
    return RigProfile("metahuman", controls, _groups_for(controls), np.zeros(len(controls), np.float32),
                      (0.0, 1.0), (), "Epic MetaHuman face CTRL_expressions_* controls")


_RIGS = {"arkit": _arkit, "metahuman": _metahuman}
_ALIASES = {"arkit52": "arkit", "arkit-52": "arkit", "arkit_52": "arkit", "mh": "metahuman"}
RIG_NAMES: tuple[str, ...] = tuple(_RIGS)


def get_rig(name: str) -> RigProfile:
    """A built-in profile by name: ``arkit`` (or ``arkit52``) or ``metahuman`` (or ``mh``)."""
    key = name.strip().lower()
    key = _ALIASES.get(key, key)
    if key not in _RIGS:
        raise FactsError(f"unknown rig {name!r} (known: {', '.join(RIG_NAMES)})")
    return _RIGS[key]()


def detect_rig(names: Sequence[str]) -> RigMatch:
    """The built-in profile that explains ``names`` best, or a custom one.

    A built-in profile wins when it matches at least half of the columns that are not its
    known extras; otherwise the result is :func:`custom_rig` of ``names`` (all matched).
    """
    best: RigMatch | None = None
    for rig_name in RIG_NAMES:
        m = get_rig(rig_name).match(names)
        if best is None or len(m.mapping) > len(best.mapping):
            best = m
    if best is not None and best.mapping and len(best.mapping) >= 0.5 * (len(names) - len(best.extra)):
        return best
    rig = custom_rig(names)
    return RigMatch(rig, {n: n for n in rig.controls}, (), (), ())


def profile_of(rig: str, names: Sequence[str]) -> RigProfile:
    """The built-in profile ``rig`` names, or for any other rig name :func:`custom_rig` of ``names``
    (the controls' own names decide their groups)."""
    try:
        return get_rig(rig)
    except FactsError:
        return custom_rig(names)


def mouth_indices(rig: str, names: Sequence[str]) -> list[int]:
    """Column indices of the mouth controls (lips, jaw, tongue) among ``names``.

    A built-in ``rig`` uses its profile's ``mouth`` group; any other rig name groups the
    controls by keyword (:func:`custom_rig`). Raises :class:`FactsError` when no control is a
    mouth control.
    """
    names = tuple(names)
    mouth = set(profile_of(rig, names).groups.get("mouth", ()))
    idx = [i for i, name in enumerate(names) if name in mouth]
    if not idx:
        raise FactsError(f"none of the {len(names)} controls is in rig {rig!r}'s mouth group")
    return idx
