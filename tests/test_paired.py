"""Paired comparison of refiners by scene (reports.paired) and its table in the report."""
from reports.paired import holm_adjusted, paired_comparison, parts_picked, sign_test_p


def _picks(refiner: str, per_scene: dict, sweep=None) -> list[dict]:
    """Pick rows: for each scene id, a (successes, failures) pair."""
    rows = []
    for scene, (ok, bad) in per_scene.items():
        rows += [{"refiner": refiner, "scene_id": scene, "success": True, "sweep_value": sweep}] * ok
        rows += [{"refiner": refiner, "scene_id": scene, "success": False, "sweep_value": sweep}] * bad
    return rows


def test_sign_test_known_values():
    assert sign_test_p(8, 0) == 2 / 2 ** 8
    assert abs(sign_test_p(1, 7) - 18 / 2 ** 8) < 1e-12  # 2 * (1 + 8) / 256
    assert sign_test_p(0, 0) == 1.0 and sign_test_p(3, 3) == 1.0


def test_a_refiner_ahead_in_every_scene_is_significant_and_the_pair_is_antisymmetric():
    picks = _picks("a", {s: (2, 1) for s in range(8)}) + _picks("b", {s: (1, 2) for s in range(8)})
    picks += _picks("c", {s: (2, 1) if s < 4 else (1, 0) for s in range(8)})
    P = paired_comparison(picks)
    ab, ba = P["a"]["b"], P["b"]["a"]
    assert (ab["ahead"], ab["behind"], ab["ties"], ab["scenes"]) == (8, 0, 0, 8)
    assert (ba["ahead"], ba["behind"]) == (0, 8) and ab["p"] == ba["p"] == 2 / 2 ** 8
    assert ab["parts_per_scene_diff"] == 1.0 and ba["parts_per_scene_diff"] == -1.0
    ac = P["a"]["c"]  # level in scenes 0-3, one more part in 4-7
    assert (ac["ahead"], ac["behind"], ac["ties"]) == (4, 0, 4) and ac["p"] == 2 / 2 ** 4
    assert set(P) == {"a", "b", "c"} and "a" not in P["a"]


def test_only_scenes_both_picked_are_paired_and_sweep_levels_are_separate_scenes():
    picks = _picks("a", {0: (1, 0), 1: (1, 0)}, sweep=0.0) + _picks("a", {0: (0, 1)}, sweep=0.3)
    picks += _picks("b", {0: (0, 1)}, sweep=0.0) + _picks("b", {0: (1, 0)}, sweep=0.3)
    assert parts_picked(picks)["a"] == {(0, 0.0): 1, (1, 0.0): 1, (0, 0.3): 0}
    ab = paired_comparison(picks)["a"]["b"]
    assert (ab["scenes"], ab["ahead"], ab["behind"]) == (2, 1, 1) and ab["p"] == 1.0


def test_the_report_table_marks_significant_pairs():
    from reports.report import _paired_table

    picks = _picks("a", {s: (2, 0) for s in range(8)}) + _picks("b", {s: (1, 1) for s in range(8)})
    page = _paired_table(paired_comparison(picks), ["a", "b"])
    assert "<b>8-0 (p 0.008, Holm 0.008)</b>" in page and "0-8 (p 0.008, Holm 0.008)" in page  # one pair: no adjustment
    assert "Paired by scene" in page


def test_holm_adjustment_known_values_and_every_pair_carries_it():
    adj = holm_adjusted([0.01, 0.04, 0.03, 0.5])  # sorted: 0.01 x 4, 0.03 x 3, 0.04 x 2, 0.5 x 1
    assert [round(a, 10) for a in adj] == [0.04, 0.09, 0.09, 0.5]
    assert holm_adjusted([0.6, 0.6]) == [1.0, 1.0] and holm_adjusted([]) == []
    picks = _picks("a", {s: (2, 0) for s in range(8)}) + _picks("b", {s: (1, 1) for s in range(8)})
    picks += _picks("c", {s: (1, 1) for s in range(8)})
    P = paired_comparison(picks)  # a-b and a-c at p = 2/256, b-c all ties (p = 1), three pairs
    assert P["a"]["b"]["p_holm"] == P["b"]["a"]["p_holm"] == 3 * 2 / 256 and P["b"]["c"]["p_holm"] == 1.0


def test_the_text_table_lists_each_pair_once_leader_first_most_significant_first():
    from reports.paired import paired_lines

    picks = _picks("a", {s: (2, 1) for s in range(8)}) + _picks("b", {s: (1, 2) for s in range(8)})
    picks += _picks("c", {s: (2, 1) if s < 4 else (1, 0) for s in range(8)})
    lines = paired_lines(paired_comparison(picks))
    assert len(lines) == 1 + 3 and lines[0].startswith("paired by scene")
    first = lines[1].split()
    assert first[:4] == ["a", "vs", "b", "8-0-0"] and float(first[4]) == 1.0
    assert float(first[5]) == round(2 / 2 ** 8, 3) and first[-1] == "*"  # Holm: 3 x 0.0078 < 0.05
    assert any(line.split()[:4] == ["c", "vs", "b", "4-0-4"] for line in lines[1:])
    assert any(line.split()[:4] == ["a", "vs", "c", "4-0-4"] for line in lines[1:])
