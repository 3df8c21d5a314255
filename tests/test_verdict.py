"""The verdict of ``facts evaluate``: the model against each statistic, beats / beaten / a trade-off."""

from __future__ import annotations

from typing import Any

from facts.evaluation.verdict import verdict


def _row(judged: float, closures: float = 1.0, mouth: float = 0.9, jitter: float = 1.0) -> dict[str, Any]:
    return {"judged_target_lowest": judged, "closures_kept": closures, "mouth_correlation": mouth,
            "jitter_ratio": jitter}


def _metrics(model: dict[str, Any], **stats: dict[str, Any]) -> dict[str, Any]:
    return {"transferred": model, "baselines": {"unchanged": _row(0.0, mouth=1.0), **stats}}


def test_a_model_behind_no_statistic_beats_them() -> None:
    v = verdict(_metrics(_row(0.9), mean_shift=_row(0.3), moment_matching=_row(0.9, mouth=0.88),
                         spectral_matching=_row(0.8, jitter=1.04)))
    assert v["outcome"] == "beats" and v["beats_statistics"] and v["behind"] == {}
    assert v["best_statistic"] == "moment_matching"
    assert v["line"].startswith("the model beats every statistic") and "0.900" in v["line"]
    assert v["ahead"] == {"mean_shift": ["judged the target 0.900 vs 0.300"],
                          "spectral_matching": ["judged the target 0.900 vs 0.800"]}


def test_a_statistic_as_good_on_every_count_beats_the_model_and_is_named_with_its_method() -> None:
    v = verdict(_metrics(_row(0.7, closures=0.97), mean_shift=_row(0.2),
                         moment_matching=_row(0.9, closures=1.0)))
    assert v["outcome"] == "beaten" and not v["beats_statistics"]
    assert v["beaten_by"] == ["moment_matching"]
    assert "moment matching" in v["line"] and "--method moments" in v["line"]
    assert "judged the target 0.700 vs 0.900" in v["line"] and "closures kept 0.970 vs 1.000" in v["line"]


def test_a_statistic_ahead_on_content_but_behind_on_style_is_a_trade_off_with_its_share_shown() -> None:
    # the mean shift keeps more of the mouth but is seldom judged the target; spectral matching
    # keeps the jitter nearer 1 and is judged the target less often
    v = verdict(_metrics(_row(0.9, mouth=0.82, jitter=0.86), mean_shift=_row(0.0, mouth=0.87, jitter=0.85),
                         moment_matching=_row(0.4, mouth=0.81, jitter=0.77),
                         spectral_matching=_row(0.6, mouth=0.80, jitter=0.99)))
    assert v["outcome"] == "trade-off" and v["beaten_by"] == [] and not v["beats_statistics"]
    assert set(v["behind"]) == {"mean_shift", "spectral_matching"}
    assert v["behind"]["spectral_matching"] == ["jitter ratio 0.860 vs 0.990"]
    assert "mean shift (judged the target 0.000): mouth correlation 0.820 vs 0.870" in v["line"]
    assert "best statistic, spectral matching, 0.600" in v["line"]


def test_differences_within_the_tolerances_do_not_count() -> None:
    v = verdict(_metrics(_row(0.5, closures=0.99, mouth=0.88, jitter=1.06),
                         moment_matching=_row(0.5, closures=1.0, mouth=0.9, jitter=1.02)))
    assert v["outcome"] == "beats" and v["behind"] == {} and v["ahead"] == {}


def test_no_verdict_without_a_judged_share_or_statistics() -> None:
    assert verdict(_metrics({**_row(0.5), "judged_target_lowest": None}, mean_shift=_row(0.2))) is None
    assert verdict({"transferred": _row(0.5), "baselines": {"unchanged": _row(0.0)}}) is None
