"""The ablation's Table 1 analogue (commands/_ablation.py): rows in the paper's order, the judge
V's columns from the judge's metrics, and the mean (min..max) over seeds."""

from __future__ import annotations

from facts.commands._ablation import ARMS, BASELINE_ROWS, CAPTURED, COLUMNS, mean_table_lines, table_lines


def _metrics(agree: float, style: float, mouth: float) -> dict:
    block = {"viseme_agreement": agree, "viseme_audio_agreement": agree - 0.3, "bilabial_closure": 1.0,
             "style_acc": style, "style_acc_per_axis": {"actor": 1.0, "emotion": style}, "cycle_error": 0.01,
             "jitter_ratio": 1.0}
    captured = {**block, "viseme_agreement": 1.0, "style_acc": 0.99}
    return {"transferred": block, "captured": captured,
            "paired": {"model": {"mouth": mouth}, "unchanged": {"mouth": 0.05}}}


def _doc(shift: float) -> dict:
    losses = [loss for loss, _ in ARMS]
    return {"results": {loss: _metrics(0.8 + 0.01 * k + shift, 0.9, 0.02 + shift) for k, loss in enumerate(losses)},
            "judge": {loss: _metrics(0.7 + 0.01 * k + shift, 0.9, 0.02 + shift) for k, loss in enumerate(losses)}}


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip("|").split("|")]


def test_one_seed_table_has_the_judges_columns():
    lines = table_lines(_doc(0.0))
    heads = _cells(lines[0])[1:]
    assert len(heads) == len(COLUMNS)
    rows = {_cells(line)[0]: dict(zip(heads, _cells(line)[1:])) for line in lines[2:]}
    assert list(rows) == [label for _, label in ARMS] + [CAPTURED]
    full = rows["Ours full"]
    assert full["V(G(x)) vs V(x) ↑"] == "0.820" and full["judge V: G(x) vs x ↑"] == "0.720"
    assert full["emotion acc. (E) ↑"] == "0.900" and full["mouth err. to truth ↓"] == "0.0200"
    assert rows[CAPTURED]["judge V: G(x) vs x ↑"] == "1.000" and rows[CAPTURED]["mouth err. to truth ↓"] == "0.0500"


def test_a_document_without_a_judge_leaves_its_columns_empty():
    doc = _doc(0.0)
    del doc["judge"]
    row = _cells(table_lines(doc)[2])
    assert row[0] == ARMS[0][1] and row[3] == "-" and row[4] == "-" and row[2] == "0.800"


def test_mean_table_over_seeds_gives_mean_and_range():
    lines = mean_table_lines([_doc(0.0), _doc(0.02)])
    heads = _cells(lines[0])[1:]
    rows = {_cells(line)[0]: dict(zip(heads, _cells(line)[1:])) for line in lines[2:]}
    assert rows["Ours w/o viseme loss"]["V(G(x)) vs V(x) ↑"] == "0.810 (0.800..0.820)"
    assert rows["Ours full"]["judge V: G(x) vs x ↑"] == "0.730 (0.720..0.740)"
    assert CAPTURED in rows


def test_baselines_follow_the_captured_row_with_their_own_paired_errors():
    doc = _doc(0.0)
    for loss in doc["results"]:
        doc["results"][loss]["baselines"] = {
            "mean_shift": {"viseme_agreement": 0.88, "style_acc": 0.97},
            "moment_matching": {"viseme_agreement": 0.91, "style_acc": 0.99}}
        doc["results"][loss]["paired"].update({"mean_shift": {"face": 0.028, "mouth": 0.023},
                                               "moment_matching": {"face": 0.021, "mouth": 0.012}})
        doc["judge"][loss]["baselines"] = {"moment_matching": {"viseme_agreement": 0.90}}
    lines = table_lines(doc)
    heads = _cells(lines[0])[1:]
    rows = {_cells(line)[0]: dict(zip(heads, _cells(line)[1:])) for line in lines[2:]}
    labels = [label for _, label in BASELINE_ROWS]
    assert list(rows)[-3:] == [CAPTURED, *labels]
    moments = rows[labels[1]]
    assert moments["face err. to truth ↓"] == "0.0210" and moments["V(G(x)) vs V(x) ↑"] == "0.910"
    assert moments["judge V: G(x) vs x ↑"] == "0.900" and rows[labels[0]]["judge V: G(x) vs x ↑"] == "-"
    assert moments["cycle ↓"] == "-"
