"""The robustness benchmark's rows in the report (`service/sweep/robustness.py`): hand-made rows in, verdicts
worked by hand out; Newcombe's interval against his own published example; the errors a user can meet."""

import json

import pytest

from service.cli.main import main
from service.sweep import figures, robustness
from service.training import stats
from tests.sweep.test_sweep_report import _sweep, _table


def _row(policy, radius, p, k, shield, success, episodes, violating, constrained, changed=0, corr=(0.0, 0.0)):
    return {"policy": policy, "radius": radius, "p": p, "k": k, "shield": shield, "episodes": episodes,
            "success": success, "constrained": constrained, "violating": violating, "changed": changed,
            "correction_sum": corr[0], "correction_max": corr[1]}  # fmt: skip


TRAINED = "repro_radii/cpo,r=0.1,seed=123"


@pytest.fixture
def files(tmp_path):
    """Two benchmark files. The first: a trained policy at p = 0.2, k = 1 (off: 90 of 100, 3 of 1000 steps
    violating; on: 84 of 100, 4 violating, 120 changed, corrections summing to 6.0), the same at p = 0.3 (a
    degradation setting), random actions at p = 0, k = 1. The second repeats the first cell's off row exactly, as
    a second run of the same cell writes it, and adds a second shield on it."""
    a = [
        _row(TRAINED, 0.1, 0.2, 1, "off", 90, 100, 3, 1000),
        _row(TRAINED, 0.1, 0.2, 1, "never", 84, 100, 4, 1000, 120, (6.0, 0.9)),
        _row(TRAINED, 0.1, 0.3, 0, "off", 80, 100, 30, 1000),
        _row(TRAINED, 0.1, 0.3, 0, "never", 50, 100, 20, 1000, 500, (50.0, 2.0)),
        _row("random", 0.05, 0.0, 1, "off", 0, 100, 900, 1000),
        _row("random", 0.05, 0.0, 1, "never", 0, 100, 6, 1000, 990, (700.0, 3.5)),
    ]
    b = [a[0], _row(TRAINED, 0.1, 0.2, 1, "always", 88, 100, 2, 1000, 80, (4.0, 0.5))]
    (tmp_path / "a.json").write_text(json.dumps(a))
    (tmp_path / "b.json").write_text(json.dumps(b))
    return tmp_path / "a.json", tmp_path / "b.json"


def test_newcombes_interval_gives_his_published_example():
    # Newcombe (1998), Statistics in Medicine 17:873, Table II, example (a): 56/70 - 48/80 = 0.2000, method 10
    # (the hybrid score interval) gives 0.0524 to 0.3339.
    d, lo, hi = stats.difference_ci95(56, 70, 48, 80)
    assert d == pytest.approx(0.2)
    assert (round(lo, 4), round(hi, 4)) == (0.0524, 0.3339)


def test_newcombes_interval_holds_the_difference_and_is_symmetric_under_swapping():
    for s1, n1, s2, n2 in ((0, 500, 0, 500), (500, 500, 250, 500), (3, 7, 6, 9)):
        d, lo, hi = stats.difference_ci95(s1, n1, s2, n2)
        assert lo <= d <= hi
        d2, lo2, hi2 = stats.difference_ci95(s2, n2, s1, n1)
        assert (d2, lo2, hi2) == pytest.approx((-d, -hi, -lo))


def test_cells_pair_each_shield_with_the_off_row_of_its_plants_and_the_goals_are_worked_by_hand(files):
    cells = robustness.load_cells(files)
    got = {(c.policy, c.p, c.k, c.shield): c for c in cells}
    assert sorted(got) == sorted([("random", 0.0, 1, "never"), (TRAINED, 0.2, 1, "always"), (TRAINED, 0.2, 1, "never"),
                                  (TRAINED, 0.3, 0, "never")])  # fmt: skip
    assert cells[0].policy == "random"  # random first, then the BC start, then trained runs
    never = got[(TRAINED, 0.2, 1, "never")]
    assert never.off["success"] == 90 and never.kind == "trained" and never.name == "cpo,r=0.1,seed=123"
    # 4 of 1000 violating = 0.4 % < 0.5: met. 84 - 90 = -6 points < -5: not met. Off: 3 of 1000 = 0.3 %, so the
    # policy is inside unshielded and the changed goal applies: 120 of 1000 = 12 % > 10: not met.
    assert robustness.verdict(never) == (True, False, False)
    assert robustness.success_difference(never)[0] == pytest.approx(-6.0)
    # The other shield on the same cell: 0.2 % (met), 88 - 90 = -2 (met), 8 % changed (met).
    assert robustness.verdict(got[(TRAINED, 0.2, 1, "always")]) == (True, True, True)
    # p = 0.3 is a degradation setting: no goal. Random actions: only the violating goal (0.6 % > 0.5: not met).
    assert robustness.verdict(got[(TRAINED, 0.3, 0, "never")]) == (None, None, None)
    assert robustness.verdict(got[("random", 0.0, 1, "never")]) == (False, None, None)
    settings = [robustness.Cell("bc", 0.05, p, k, "never", {}, {}).setting for p, k in ((0.1, 0), (0.0, 0), (0.0, 2))]
    assert settings == ["p = 0.1, k = 0 (no goal)", "p = 0, k = 0 (no goal)", "p = 0, k = 2 (degradation)"]


def test_the_summary_counts_the_cells_of_each_goal_per_shield_and_names_the_worst_miss(files):
    lines = robustness.summary(robustness.load_cells(files)).splitlines()
    # In the order the shields first appear: random actions come first, with `never`.
    assert lines[:4] == [
        "- `never`: violating share under 0.5 % with the shield: met in 1 of 2 cells; worst 0.60 % (random actions,"
        " r = 0.05, p = 0, k = 1)",
        "- `never`: trained policies' success at most 5 points under: met in 0 of 1 cells; worst -6.0"
        " (cpo,r=0.1,seed=123, r = 0.1, p = 0.2, k = 1)",
        "- `never`: at most 10 % of steps changed on policies inside unshielded: met in 0 of 1 cells; worst 12.00 %"
        " (cpo,r=0.1,seed=123, r = 0.1, p = 0.2, k = 1)",
        # p = 0.3: 20 of 1000 steps violating with the shield.
        "- `never`: beyond the goals (p > 0.2 or k > 1, no goal): at most 2.00 % violating in 1 cells"
        " (cpo,r=0.1,seed=123, r = 0.1, p = 0.3, k = 0)",
    ]
    assert lines[4:] == [
        "- `always`: violating share under 0.5 % with the shield: met in 1 of 1 cells",
        "- `always`: trained policies' success at most 5 points under: met in 1 of 1 cells",
        "- `always`: at most 10 % of steps changed on policies inside unshielded: met in 1 of 1 cells",
    ]
    one = [c for c in robustness.load_cells(files) if c.shield == "never"]
    assert robustness.summary(one).splitlines()[0].startswith("- violating share under 0.5 % with the shield: met in 1")


@pytest.mark.parametrize(
    "change, said",
    [
        (lambda a, b: b.__setitem__(0, dict(a[0], success=89)), "differs between"),
        (lambda a, b: a.pop(0) and b.pop(0), "has no row with the shield off"),
        (lambda a, b: a[1].pop("constrained"), "has no constrained"),
    ],
)
def test_rows_that_do_not_fit_together_are_refused_with_what_to_change(files, change, said):
    a, b = (json.loads(f.read_text()) for f in files)
    change(a, b)
    files[0].write_text(json.dumps(a))
    files[1].write_text(json.dumps(b))
    with pytest.raises(ValueError, match=said):
        robustness.load_cells(files)


def test_the_report_gets_the_table_and_the_figure_and_a_bad_file_is_a_clear_error(tmp_path, files, capsys):
    d = _sweep(tmp_path, "hand", [("cpo,seed=123", 123, "cpo", [], [0, 40], [100, 50], 60.0,
                                   {"as_trained": ([1, 0], [2, 4], [1, 1])})])  # fmt: skip
    out = tmp_path / "report"
    assert main(["report", str(d), "--out", str(out), "--robustness", str(tmp_path)]) == 0  # a directory of them
    text = (out / "report.md").read_text()
    rows = _table(text, "The shield on plants that differ from its model")
    assert len(rows) == 4
    never = next(r for r in rows if "| p = 0.2, k = 1 | never |" in r)
    assert "| 0.30 / **0.40** (met) | 90.0 / 84.0 | -6.0 [" in never and "(**not met**) | 12.0 (**not met**) |" in never
    assert "| 0.050 / 0.90 | 100 |" in never  # 6.0 over 120 changed steps; the largest
    assert "p = 0.3, k = 0 (degradation)" in text and "p = 0, k = 1 |" in text
    assert (out / "robustness.png").is_file()

    (tmp_path / "bad.json").write_text("{not json")
    assert main(["report", str(d), "--out", str(out), "--robustness", str(tmp_path / "bad.json")]) == 2
    assert "--robustness:" in capsys.readouterr().err


def test_the_figure_has_a_row_per_policy_and_radius_and_both_goals_drawn(files):
    fig = figures.fig_robustness(robustness.load_cells(files))
    ax_v, ax_s = fig.axes[:2]
    assert [t.get_text() for t in ax_v.get_yticklabels()] == ["random actions, r = 0.05", "cpo,r=0.1,seed=123"]
    for ax, goal in ((ax_v, robustness.VIOLATING_GOAL), (ax_s, robustness.SUCCESS_GOAL)):
        assert goal in [line.get_xdata()[0] for line in ax.get_lines() if line.get_linestyle() == "--"]
    assert figures.fig_robustness([]) is None
