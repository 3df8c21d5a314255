"""ARKit -> MetaHuman retargeting with Epic's own pose weights.

Epic drives a MetaHuman face from Live Link Face through the ``mh_arkit_mapping_pose`` pose
asset: each ARKit shape sets some ``CTRL_expressions_*`` controls by a weight
(``toolkit/data/derived_mh_arkit_mapping_pose_weights.csv``, the default pose subtracted).
Here that is linear: ``mh = W @ arkit`` with ``W`` [250, 52], then clipped to the controls'
range (0..1). Curves that are not ``CTRL_expressions_*`` (wrinkle maps) are left out.
ARKit ``mouthClose`` has no pose in the asset, so it does not move any control.

Offers :func:`arkit_to_metahuman_weights`, :func:`arkit_to_metahuman`, :func:`to_rig` and
:func:`filled_controls` (what ``fill_missing`` would fill).
Raises :class:`~facts.toolkit.errors.FactsError` when the clip lacks ARKit shapes (unless
filled) or a conversion between the rigs asked for does not exist.
"""

from __future__ import annotations

import csv
from functools import cache
from importlib import resources

import numpy as np

from .clip import Clip
from .errors import FactsError
from .rigs import MH_PREFIX, control_key, detect_rig, get_rig


@cache
def arkit_to_metahuman_weights() -> np.ndarray:
    """``W`` float32 [250, 52]: MetaHuman controls (profile order) from ARKit shapes."""
    arkit = get_rig("arkit")
    mh = get_rig("metahuman")
    a_index = {control_key(c): i for i, c in enumerate(arkit.controls)}
    m_index = {c: i for i, c in enumerate(mh.controls)}
    w = np.zeros((len(mh.controls), len(arkit.controls)), dtype=np.float64)
    path = resources.files("facts.toolkit").joinpath("data/derived_mh_arkit_mapping_pose_weights.csv")
    text = path.read_text("utf-8")
    rows = csv.reader(text.splitlines())
    next(rows)  # header: arkit_pose, metahuman_curve, weight
    for pose, curve, weight in rows:
        if not curve.startswith(MH_PREFIX):
            continue
        w[m_index[curve], a_index[control_key(pose)]] += float(weight)
    w32 = w.astype(np.float32)
    w32.setflags(write=False)  # cached and shared: nobody may change it
    return w32


def arkit_to_metahuman(clip: Clip, fill_missing: bool | None = None) -> Clip:
    """The MetaHuman clip Epic's pose asset makes of an ARKit clip (rows, rate, extras kept)."""
    arkit = get_rig("arkit").select(clip, fill_missing)
    mh = get_rig("metahuman")
    lo, hi = mh.value_range or (-np.inf, np.inf)
    w = arkit_to_metahuman_weights().astype(np.float64)
    values = np.clip(arkit.values.astype(np.float64) @ w.T, lo, hi)
    return clip.replace(values=values.astype(np.float32), names=mh.controls)


def filled_controls(clip: Clip, rig: str) -> tuple[str, ...]:
    """The controls :func:`to_rig` fills with neutral values for ``clip`` under ``fill_missing``
    (the ARKit shapes it lacks when retargeting ARKit to MetaHuman)."""
    target = get_rig(rig)
    found = detect_rig(clip.names).profile
    source = get_rig("arkit") if found.name == "arkit" and target.name == "metahuman" else target
    return source.match(clip.names).missing


def to_rig(clip: Clip, rig: str, fill_missing: bool | None = None) -> Clip:
    """``clip`` in rig ``rig``: selected when it already is that rig, retargeted from ARKit
    to MetaHuman, else a :class:`FactsError` saying the conversion does not exist."""
    target = get_rig(rig)
    found = detect_rig(clip.names).profile
    if found.name == "arkit" and target.name == "metahuman":
        return arkit_to_metahuman(clip, fill_missing)
    if found.name in (target.name, "custom"):
        return target.select(clip, fill_missing)
    raise FactsError(f"{clip.source or '<clip>'}: no conversion from a {found.name} clip to {target.name} "
                     "(only ARKit -> MetaHuman is known)")
