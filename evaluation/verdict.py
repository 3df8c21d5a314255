"""The evaluation's verdict: the model against each statistic on the same data, in one line.

A statistic and the model are compared on what a transfer is for: being judged the target
style (by the lowest of the judges) and keeping the content (lip closures, the mouth's motion,
a jitter ratio near 1). One may be ahead on some and behind on others, so the verdict has three
outcomes (``outcome``):

- ``beats``: the model is behind no statistic on any of them;
- ``beaten``: some statistic is at least as good on every one and better on one: the line names
  it and the ``facts transfer --method`` that runs it;
- ``trade-off``: each statistic the model is behind on something, it is ahead of on something
  else; the line says on what, with each statistic's judged share beside it (a mean shift that
  keeps more of the mouth but is seldom judged the target is not the same choice as a spectral
  matching judged the target as often).

- :func:`verdict`: the verdict of ``facts evaluate``'s metrics (``None`` without judges).
- :data:`CONTENT_TOLERANCE`, :data:`JITTER_TOLERANCE`: how far apart two outputs' content may be
  and still count as keeping as much.

Raises nothing: a metric missing on either side is not compared.
"""

from __future__ import annotations

from typing import Any

from .baselines import METHOD_OF

#: How far a model's content may fall short of a statistic's and still count as keeping as much.
CONTENT_TOLERANCE = {"closures_kept": 0.02, "mouth_correlation": 0.03}
#: How much farther from 1 one jitter ratio may be than another's and still count as as near.
JITTER_TOLERANCE = 0.05
#: The statistical baselines a model is compared with.
STATISTICS = ("mean_shift", "moment_matching", "spectral_matching")

_STYLE = "judged_target_lowest"


def _name(key: str) -> str:
    return key.replace("_", " ")


def _compare(model: dict[str, Any], stat: dict[str, Any]) -> tuple[dict[str, str], dict[str, str]]:
    """``(behind, ahead)``: per count (its metric's key), where the model falls short of the statistic
    and where it does better, as the line says it."""
    behind: dict[str, str] = {}
    ahead: dict[str, str] = {}
    m, s = model.get(_STYLE), stat.get(_STYLE)
    if m is not None and s is not None and m != s:
        (behind if m < s else ahead)[_STYLE] = f"judged the target {m:.3f} vs {s:.3f}"
    for key, tol in CONTENT_TOLERANCE.items():
        m, s = model.get(key), stat.get(key)
        if m is not None and s is not None and abs(m - s) > tol:
            (behind if m < s else ahead)[key] = f"{_name(key)} {m:.3f} vs {s:.3f}"
    m, s = model.get("jitter_ratio"), stat.get("jitter_ratio")
    if m is not None and s is not None and abs(abs(m - 1) - abs(s - 1)) > JITTER_TOLERANCE:
        (behind if abs(m - 1) > abs(s - 1) else ahead)["jitter_ratio"] = f"jitter ratio {m:.3f} vs {s:.3f}"
    return behind, ahead


def verdict(metrics: dict[str, Any]) -> dict[str, Any] | None:
    """The model against every statistical baseline of ``metrics`` (see the module doc).

    Returns ``outcome``, ``line``, ``beats_statistics`` (the outcome is ``beats``), ``behind`` and
    ``ahead`` (per statistic, the counts on which the model falls short of it or does better),
    ``beaten_by`` (the statistics as good on every count and better on one) and
    ``best_statistic`` (the one judged the target most often by the lowest judge).
    """
    model = metrics["transferred"]
    rows = {b: metrics["baselines"][b] for b in STATISTICS if b in metrics.get("baselines", {})}
    if model.get(_STYLE) is None or not rows:
        return None
    compared = {name: _compare(model, b) for name, b in rows.items()}
    behind = {name: list(why.values()) for name, (why, _) in compared.items() if why}
    ahead = {name: list(why.values()) for name, (_, why) in compared.items() if why}
    beaten_by = [name for name in behind if name not in ahead]
    best = max(rows, key=lambda k: rows[k].get(_STYLE) or 0.0)
    if not behind:
        outcome = "beats"
        line = (f"the model beats every statistic on this data: judged the target {model[_STYLE]:.3f} "
                f"by the lowest judge, the best statistic ({_name(best)}) "
                f"{rows[best][_STYLE]:.3f}, keeping as much content")
    elif beaten_by:
        outcome = "beaten"
        name = beaten_by[0]
        line = (f"the model does not beat {_name(name)} on this data, which is as good on every count: "
                + "; ".join(behind[name]) + f" (use facts transfer --method {METHOD_OF[name]})")
        if len(beaten_by) > 1:
            line += f"; nor {', '.join(_name(n) for n in beaten_by[1:])}"
    else:
        outcome = "trade-off"
        parts = []
        for name in behind:
            why = compared[name][0]
            content = [w for key, w in why.items() if key != _STYLE] or ["judged the target more often"]
            parts.append(f"{_name(name)} (judged the target {rows[name][_STYLE]:.3f}): " + ", ".join(content))
        line = (f"neither the model nor any statistic beats the other on every count on this data: the model is "
                f"judged the target {model[_STYLE]:.3f} by the lowest judge (best statistic, {_name(best)}, "
                f"{rows[best][_STYLE]:.3f}) and is behind " + "; ".join(parts))
    return {"outcome": outcome, "beats_statistics": outcome == "beats", "line": line, "behind": behind,
            "ahead": ahead, "beaten_by": beaten_by, "best_statistic": best}
