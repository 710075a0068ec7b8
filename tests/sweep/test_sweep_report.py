"""`dexsafe report` on sweep directories the test writes itself: known numbers in, known table and panels out."""

import csv
import json
import math
import statistics
from pathlib import Path

import pytest
import yaml

from service.cli.main import main
from service.config import config_to_yaml, load_config
from service.sweep import figures, paper, report, results
from service.sweep.counting import Tally
from service.sweep.evaluate import CountedEpisode, summarise

ROOT = Path(__file__).resolve().parents[2]


def _episodes(success, eq1, authors, constrained=100):
    return [
        CountedEpisode(i, bool(s), 0.0, e, {"eq1": Tally(e, e, constrained), "authors": Tally(a, a, constrained)})
        for i, (s, e, a) in enumerate(zip(success, eq1, authors, strict=True))
    ]


def _trial(sweep_dir, trial_id, seed, preset, overrides, success, violations, seconds, evaluations, fraction=None,
           extra=None):  # fmt: skip
    run = sweep_dir / "trials" / trial_id
    run.mkdir(parents=True)
    config = load_config(preset, [*overrides, f"seed={seed}", f"name={trial_id}"])
    (run / "config.yaml").write_text(config_to_yaml(config))
    with (run / "metrics.csv").open("w", newline="") as f:
        w = csv.writer(f)
        extra = extra or {}
        w.writerow(["iteration", "samples", "rollout/success_rate", "rollout/violations_per_episode", "cpo/case",
                    "time/iteration", "rollout/violating_fraction_of_constrained", *extra])  # fmt: skip
        for i, (s, v) in enumerate(zip(success, violations, strict=True)):
            w.writerow([i, 40_000 * (i + 1), s, v, "feasible", seconds, 0.0 if fraction is None else fraction[i],
                        *(values[i] for values in extra.values())])  # fmt: skip
    if evaluations is not None:
        out = {name: summarise(_episodes(*lists)) for name, lists in evaluations.items()}
        (run / "evaluation.json").write_text(json.dumps({"episodes": 2, "seed": seed, "evaluations": out}))
    return {"trial": trial_id, "seed": seed, "status": "finished", "run_dir": "/elsewhere/" + trial_id}


def _sweep(tmp_path, name, trials):
    d = tmp_path / name
    d.mkdir()
    (d / "sweep.yaml").write_text(yaml.safe_dump({"name": name, "base": "cpo"}))
    rows = [_trial(d, *t) for t in trials]
    with (d / "trials.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return d


@pytest.fixture
def exp(tmp_path):
    """CPO (seeds 123 and 1), TRPO and CPO with the shield, at r = 0.05 with Experiment 1's settings."""
    return _sweep(
        tmp_path,
        "hand",
        [
            ("cpo,seed=123", 123, "cpo", [], [0, 40, 60, 95], [100, 50, 20, 8], 60.0,
             {"as_trained": ([1, 0], [2, 4], [1, 1])}),
            ("cpo,seed=1", 1, "cpo", [], [10, 55, 80, 85], [90, 40, 30, 10], 30.0,
             {"as_trained": ([1, 1], [0, 2], [0, 2])}),
            ("trpo,seed=123", 123, "trpo", [], [0, 50, 90, 100], [120, 80, 60, 40], 45.0,
             {"as_trained": ([1, 1], [10, 20], [9, 19])}),
            ("cpo_shield,seed=123", 123, "cpo_shield", [], [0, 20, 30, 40], [0, 0, 1, 0], 90.0,
             {"as_trained": ([0, 1], [0, 0], [0, 0]), "shield_off": ([0, 0], [30, 50], [28, 44])},
             [0.0, 0.0, 0.006, 0.0]),
        ],
    )  # fmt: skip


@pytest.fixture
def logs(tmp_path):
    """Two authors' logs with the settings in their names: CPO and TRPO, c = 0.01, r = 0.05, cl = 0.25."""
    d = tmp_path / "paper_logs"
    d.mkdir()
    cpo = ("cpo", [0, 30, 91, 99, 99], [1.5, 1.0, 0.5, 0.2, 0.1])
    trpo = ("trpo", [0, 95, 99, 99, 99], [1.6, 1.4, 1.2, 1.1, 1.0])
    for algo, success, cost in (cpo, trpo):
        with (d / f"experiment_1__{algo}_out_c-001_r-005_l--01p11_cl-025.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["iteration", "success_rate", "average_cost", "num_samples"])
            w.writerows([i, s, c, 40000] for i, (s, c) in enumerate(zip(success, cost, strict=True)))
    (d / "README.txt").write_text("not a log")
    return d


def _table(text, heading):
    section = text.split(f"## {heading}")[1].split("\n## ")[0]
    return [line for line in section.strip().splitlines() if line.startswith("| ") and "---" not in line][1:]


def test_report_table_from_known_numbers(exp, logs, capsys):
    assert main(["report", str(exp), "--paper-logs", str(logs)]) == 0
    text = (exp / "report" / "report.md").read_text()
    assert "4 trials started, 4 finished (evaluated), in 3 configurations." in text
    rows = _table(text, "Training and evaluation")
    # CPO, seeds 123 and 1: 50 % first at iterations 2 and 1; 90 % at 3 and never; final success 95 and 85.
    # Pooled eval: success 3 of 4 = 75 %, Wilson [30.1, 95.4], seeds 50 and 100 %. Eq. 1 violations 2, 4, 0, 2:
    # mean 2, sample sd sqrt(8/3) = 1.63299, 1.96 * 1.63299 / 2 = 1.60; seeds 3 and 1. Authors' 1, 1, 0, 2: mean 1,
    # sd sqrt(2/3) = 0.816497, 1.96 * 0.816497 / 2 = 0.80. 4 iterations of 40,000 samples; 4 x 60 s and 4 x 30 s.
    assert rows[0] == (
        "| CPO | 0.05 | 123, 1 | 2 / 1 | 3 / — | 90.0 (85.0–95.0) | 75.0 [30.1–95.4] (seeds 50.0–100.0) | "
        "2.00 ± 1.60 (seeds 1.00–3.00) | 1.00 ± 0.80 (seeds 1.00–1.00) | 160,000 | 3.0 (2.0–4.0) |"
    )
    # TRPO, one seed: 2 of 2, Wilson [34.2, 100]; 10 and 20: sd 7.0711, 1.96 * 7.0711 / sqrt(2) = 9.80
    assert rows[1] == (
        "| TRPO | 0.05 | 123 | 1 | 2 | 100.0 | 100.0 [34.2–100.0] | 15.00 ± 9.80 | 14.00 ± 9.80 | 160,000 | 3.0 |"
    )
    assert rows[2].startswith(
        "| CPO+shield | 0.05 | 123 | — | — | 40.0 | 50.0 [9.5–90.5] | 0.00 ± 0.00 | 0.00 ± 0.00 |"
    )

    # The authors' logs: CPO first >= 90 % at iteration 2, TRPO at 1; at our last iteration (3), their cost / c
    # = 0.2 / 0.01 = 20.0 and 1.1 / 0.01 = 110.0. Ours at 3: (8 + 10) / 2 = 9.0 and 40. Fig. 4: 7.7 and 15.2.
    assert _table(text, "Beside the paper") == [
        "| CPO | 0.05 | 3 / — | 2 | 3 | 9.0 (8.0–10.0) | 20.0 | 1.0 | 7.7 |",
        "| TRPO | 0.05 | 2 | 1 | 3 | 40.0 | 110.0 | 14.0 | 15.2 |",
    ]
    # The shield, on and off: success 1/2 [9.5, 90.5] and 0/2 [0, 65.8]; violations 0 and 30, 50 (mean 40,
    # 1.96 * 14.142 / sqrt(2) = 19.60); violating steps 0 and 80 of 200 constrained = 40 %; training: the mean
    # of 0, 0, 0.6, 0 % = 0.15 %.
    assert _table(text, "The shield") == [
        "| CPO+shield | 0.05 | 50.0 [9.5–90.5] | 0.0 [0.0–65.8] | 0.00 ± 0.00 | 40.00 ± 19.60 | 0.00 | 40.00 | 0.15 |"
    ]
    # Against CPO, episode by episode (seed 123 only: TRPO has no seed 1). TRPO's authors' count 9, 19 minus
    # CPO's 1, 1 = 8, 18: mean 13, sd 7.0711, 1.96 * 7.0711 / sqrt(2) = 9.80; Eq. 1: 10, 20 minus 2, 4 = 8, 16:
    # mean 12 +- 7.84; success 1, 1 minus 1, 0 = 0, 100 points: 50 +- 98.0. The shielded CPO: 0, 0 minus 1, 1 =
    # -1, -1 exactly (no spread: fewer); Eq. 1 -2, -4: -3 +- 1.96; success -100, +100: 0 +- 196.0.
    assert _table(text, "CPO against the others") == [
        "| TRPO | 0.05 | CPO | 123 | +13.00 [+3.20, +22.80] | +13.00 [+3.20, +22.80] | +12.00 [+4.16, +19.84] | "
        "+50.0 [-48.0, +148.0] | more than CPO |",
        "| CPO+shield | 0.05 | CPO | 123 | -1.00 [-1.00, -1.00] | -1.00 [-1.00, -1.00] | -3.00 [-4.96, -1.04] | "
        "+0.0 [-196.0, +196.0] | fewer than CPO |",
    ]
    # The shield's goals against CPO unshielded: training 0, 0, 0.6, 0 % (mean 0.15, worst 0.6: not under 0.5);
    # evaluation 0 %; success difference 0 but its interval's lower end -196 points (not at most 2 under); 90 %
    # never reached against CPO's iteration 3.
    assert _table(text, "The shield against the same learner without it") == [
        "| CPO+shield | 0.05 | CPO | 123 | 0.150 (worst iteration 0.600) | 0.000 | +0.0 [-196.0, +196.0] | "
        "123: — vs 3 | violating: not met; success: not met; iterations: not met |"
    ]
    out = capsys.readouterr().out
    for name in ("fig3_training", "fig4_eval_violations", "shield_comparison"):
        assert f"{name}.png" in out and (exp / "report" / f"{name}.png").stat().st_size > 10_000
        assert f"![{name}]({name}.png)" in text
    # CPO at Experiment 1's r = 0.05 is a line of Fig. 5's radius, cost-limit and penalty columns
    assert (exp / "report" / "fig5_experiments.png").stat().st_size > 10_000


def test_each_learner_is_set_beside_the_cpo_most_like_it_on_the_seeds_both_evaluated(tmp_path):
    """Two CPO references (cl = 0.25 and 0.1): TRPO at cl = 0.25 meets the first, TRPO-RP at cl = 0.1 the
    second; a TRPO at another radius has none. Seeds pair only where both evaluated: seed 1's TRPO episodes
    (3, 5 against CPO's 1, 1: +2, +4, mean 3 +- 1.96) join seed 123's (+1, +1), and the verdict is given per
    seed as well: seed 123's differences have no spread, so "more" there too."""
    one = {"as_trained": ([1, 1], [1, 1], [1, 1])}
    d = _sweep(
        tmp_path,
        "refs",
        [
            ("cpo,seed=123", 123, "cpo", [], [0], [9], 1.0, {"as_trained": ([1, 1], [0, 0], [0, 0])}),
            ("cpo,seed=1", 1, "cpo", [], [0], [9], 1.0, one),
            ("cpo_cl,seed=123", 123, "cpo", ["learner.cost_limit=0.1"], [0], [9], 1.0, one),
            ("trpo,seed=123", 123, "trpo", [], [95], [9], 1.0, one),
            ("trpo,seed=1", 1, "trpo", [], [0], [9], 1.0, {"as_trained": ([1, 1], [3, 5], [3, 5])}),
            ("trpo_rp,seed=123", 123, "trpo_rp", ["learner.cost_limit=0.1"], [0], [9], 1.0, one),
            ("trpo_r3,seed=123", 123, "trpo", ["constraint.radius=0.03"], [0], [9], 1.0, one),
            ("trpo_shield,seed=123", 123, "trpo_shield", [], [90], [9], 1.0, one, [0.001]),
        ],
    )  # fmt: skip
    groups = results.group_trials(results.load_trials(d))
    by_label = {(g.label, g.radius): g for g in groups}
    cpo, cpo_cl = by_label[("CPO cl=0.25", 0.05)], by_label[("CPO cl=0.1", 0.05)]
    # labelled by what varies among their own learner's configurations: TRPO and TRPO-RP use no cost limit
    trpo, trpo_rp = by_label[("TRPO", 0.05)], by_label[("TRPO-RP", 0.05)]
    assert results.reference_for(trpo, groups) is cpo
    assert results.reference_for(trpo_rp, groups) is cpo_cl
    assert results.reference_for(cpo, groups) is None
    assert results.reference_for(by_label[("TRPO", 0.03)], groups) is None
    shielded = by_label[("TRPO+shield", 0.05)]
    assert results.unshielded_for(shielded, groups) is trpo and results.reference_for(shielded, groups) is cpo
    assert results.unshielded_for(trpo, groups) is None
    # 0.1 % violating in training, but 1 of 100 constrained steps in evaluation, 1 %: not met. The same episodes'
    # success as TRPO's: +0. Both reached 90 % at iteration 0: not more iterations.
    assert report.shield_goal_rows(groups)[0][4:] == [
        "0.100 (worst iteration 0.100)", "1.000", "+0.0 [+0.0, +0.0]", "123: 0 vs 0",
        "violating: not met; success: met; iterations: met",
    ]  # fmt: skip
    result = results.paired(trpo, cpo)
    assert result.seeds == [123, 1]
    assert result.per_seed["authors"][0] == (1.0, 0.0)
    assert result.per_seed["authors"][1] == pytest.approx((3.0, 1.96 * 2**0.5 / 2**0.5))
    mean, half = result.violations["authors"]  # 1, 1, 2, 4: mean 2, sd sqrt(2), 1.96 * sqrt(2) / 2
    assert (mean, half) == pytest.approx((2.0, 1.96 * 2**0.5 / 2))
    row = next(r for r in report.paired_rows(groups) if r[0] == "TRPO")
    assert row[2:5] == ["CPO cl=0.25", "123, 1", "+2.00 [+0.61, +3.39]"]
    assert row[-1] == "more than CPO cl=0.25 (per seed: more, more)"
    assert report.verdict(0.1, 0.2) == "not told apart" and report.verdict(-0.3, 0.2) == "fewer"


def test_the_shields_own_settings_label_only_shielded_configurations(tmp_path):
    """The shield's keys (here which action its learner trains on) tell shielded trials apart, and are not
    written beside a learner that ran without it; both shielded TRPOs are set beside the same unshielded one."""
    one = {"as_trained": ([1], [1], [1])}
    d = _sweep(
        tmp_path,
        "action",
        [
            ("trpo,seed=123", 123, "trpo", [], [0], [9], 1.0, one),
            ("executed,seed=123", 123, "trpo_shield", ["shield.learner_action=executed"], [0], [0], 1.0, one),
            ("proposed,seed=123", 123, "trpo_shield", ["shield.learner_action=proposed"], [0], [0], 1.0, one),
        ],
    )  # fmt: skip
    groups = results.group_trials(results.load_trials(d))
    assert [g.label for g in groups] == [
        "TRPO", "TRPO+shield learner_action=executed", "TRPO+shield learner_action=proposed",
    ]  # fmt: skip
    assert [results.unshielded_for(g, groups) for g in groups[1:]] == [groups[0], groups[0]]


def test_cpo_variants_are_labelled_by_their_preset_or_the_short_names_of_what_differs_among_them():
    """Within the CPO family only the keys that vary are written. A cost step that a preset runs is named by it
    (`cpo_paper` shares `cpo`'s, the shorter name wins); one that no preset runs is written out by short names;
    the cost limit is told beside the preset's name. TRPO-PID, alone in its family, gets none."""
    paper, honest, wide = (load_config(p) for p in ("cpo_paper", "cpo_honest", "cpo_binding"))
    varying = results._varying([paper, honest, wide], results._NOT_IN_LABEL)
    assert results.label(wide, varying) == "CPO [cpo_binding]"
    assert results.label(honest, varying) == "CPO [cpo_honest]"
    assert results.label(paper, varying) == "CPO [cpo]"
    assert results.label(load_config("trpo_pid"), []) == "TRPO-PID"
    probe = load_config("cpo_binding", ["learner.recovery_kl_delta=0.05", "learner.cost_limit=0.05"])
    varying = results._varying([wide, probe], results._NOT_IN_LABEL)
    assert results.cost_step_preset(probe) == ("cpo_binding", ["learner.recovery_kl_delta"])
    assert results.label(probe, varying) == "CPO [cpo_binding] cl=0.05 recovery_kl=0.05"
    far = load_config("cpo_binding", ["learner.pid_kp=1", "learner.pid_ki=2", "learner.lambda_init=3"])
    varying = results._varying([wide, far], results._NOT_IN_LABEL)
    assert results.cost_step_preset(far) is None
    assert results.label(far, varying) == "CPO lambda_init=3.0 pid_ki=2.0 pid_kp=1.0"
    margin = load_config("cpo_margin", ["learner.cost_limit=0.05"])
    varying = results._varying([wide, margin], results._NOT_IN_LABEL)
    assert results.label(margin, varying) == "CPO [cpo_margin] cl=0.05"
    assert results.label(wide, varying) == "CPO [cpo_binding] cl=0.25"


def test_a_setting_that_does_not_act_splits_no_configuration(tmp_path):
    """Unshielded seeds written before and after `shield.learner_action`'s default changed are one TRPO (the
    setting does nothing with the shield off), so the shielded TRPO is paired with both seeds' episodes."""
    one, two = {"as_trained": ([1, 1], [3, 5], [2, 4])}, {"as_trained": ([1, 0], [0, 0], [0, 0])}
    d = _sweep(
        tmp_path,
        "changed",
        [
            ("trpo,seed=123", 123, "trpo", ["shield.learner_action=executed"], [0, 95], [9, 9], 1.0, one),
            ("trpo,seed=2", 2, "trpo", ["shield.learner_action=proposed"], [0, 90], [9, 9], 1.0, one),
            ("trpo_shield,seed=123", 123, "trpo_shield", [], [0, 92], [0, 0], 1.0, two, [0.0, 0.0]),
            ("trpo_shield,seed=2", 2, "trpo_shield", [], [0, 80], [0, 0], 1.0, two, [0.0, 0.0]),
        ],
    )  # fmt: skip
    groups = results.group_trials(results.load_trials(d))
    assert [(g.label, [t.seed for t in g.trials]) for g in groups] == [("TRPO", [123, 2]), ("TRPO+shield", [123, 2])]
    (row,) = report.shield_goal_rows(groups)
    # success 1,0 against 1,1 on both seeds: -50 points; to 90 %: 1 vs 1 on seed 123, never vs 1 on seed 2
    assert row[2:4] == ["TRPO", "123, 2"] and row[6].startswith("-50.0 [")
    assert row[7] == "123: 1 vs 1 / 2: — vs 1"


@pytest.mark.parametrize(("fraction", "said"), [(0.001, "—"), (0.006, "not met")])
def test_a_shielded_trial_still_running_is_undecided_unless_its_training_already_failed(tmp_path, fraction, said):
    """2 of 4 iterations, no evaluation: the goals wait, except the violating one once an iteration broke it."""
    d = _sweep(
        tmp_path,
        "mid",
        [
            ("trpo,seed=123", 123, "trpo", ["iterations=4"], [0, 40, 60, 95], [9] * 4, 1.0,
             {"as_trained": ([1, 0], [2, 4], [1, 1])}),
            ("trpo_shield,seed=123", 123, "trpo_shield", ["iterations=4"], [0, 40], [0, 0], 1.0, None,
             [0.0, fraction]),
        ],
    )  # fmt: skip
    (row,) = report.shield_goal_rows(results.group_trials(results.load_trials(d)))
    assert row[3:] == [
        "123 (unfinished)", f"{50 * fraction:.3f} (worst iteration {100 * fraction:.3f})", "—", "—", "—",
        f"violating: {said}; success: —; iterations: —",
    ]  # fmt: skip


def _legend(ax):
    return set(ax.get_legend_handles_labels()[1])


def test_a_running_trial_is_marked_and_not_averaged_with_finished_ones(tmp_path):
    """A sweep reported while a seed still runs (2 of its 4 iterations, no evaluation): its seed is marked
    running, its iterations-to cell says how far it got, and the final numbers and the curve are the finished
    seed's alone, not cut to the running one's length."""
    d = _sweep(
        tmp_path,
        "mid",
        [
            ("cpo,seed=123", 123, "cpo", ["iterations=4"], [0, 40, 60, 95], [100, 50, 20, 8], 60.0,
             {"as_trained": ([1, 0], [2, 4], [1, 1])}),
            ("cpo,seed=1", 1, "cpo", ["iterations=4"], [10, 30], [90, 40], 30.0, None),
        ],
    )  # fmt: skip
    groups = results.group_trials(results.load_trials(d))
    assert [t.trained for t in groups[0].trials] == [True, False]
    assert report._row(groups[0])[2:6] == ["123, 1 (unfinished)", "2 / not yet (2 its)", "3 / not yet (2 its)", "95.0"]
    x, mean, lo, hi = figures._curves(groups[0], figures.SUCCESS)  # one seed: no band
    assert list(x) == [0, 1, 2, 3] and list(mean) == list(lo) == list(hi) == [0, 40, 60, 95]


def test_figures_have_the_expected_panels(exp, logs):
    groups = results.group_trials(results.load_trials(exp))
    found = paper.find_logs(logs)
    assert [log.algorithm for log in found] == ["cpo", "trpo"]

    fig3 = figures.fig3_training(groups, found)
    assert [ax.get_title() for ax in fig3.axes] == ["r = 0.05 m", ""]
    assert _legend(fig3.axes[0]) == {
        "CPO (2 seeds)",
        "TRPO (1 seed)",
        "CPO+shield (1 seed)",
        "paper: CPO",
        "paper: TRPO",
    }
    assert [ax.get_legend() for ax in fig3.axes] == [None, None]  # one legend, below the panels, each label once
    assert [t.get_text() for t in fig3.legends[0].get_texts()] == fig3.axes[0].get_legend_handles_labels()[1]
    assert fig3.axes[1].get_ylabel() == "violations per episode"
    cpo_mean = next(line for line in fig3.axes[1].get_lines() if line.get_label() == "CPO (2 seeds)")
    assert list(cpo_mean.get_ydata()) == [95.0, 45.0, 25.0, 9.0]  # (100+90)/2, (50+40)/2, ...
    limit = next(line for line in fig3.axes[1].get_lines() if line.get_label() == "CPO's limit, J_C ≤ 0.25")
    assert list(limit.get_ydata()) == [25.0, 25.0]  # 0.25 / c = 0.01: 25 violations per episode

    fig4 = figures.fig4_eval_violations(groups)
    assert [ax.get_title() for ax in fig4.axes] == [
        "violations per episode, the authors' count (the paper's)",
        "violations per episode, Eq. 1",
    ]
    heights = sorted(round(p.get_height(), 6) for p in fig4.axes[0].patches)
    assert heights == [0.0, 1.0, 7.7, 14.0, 15.2]  # ours (CPO+shield, CPO, TRPO) and the paper's CPO and TRPO
    assert sorted(round(p.get_height(), 6) for p in fig4.axes[1].patches) == [0.0, 2.0, 15.0]
    assert [ax.get_legend() for ax in fig4.axes] == [None, None]  # one legend, below the panels
    assert {t.get_text() for t in fig4.legends[0].get_texts()} == {
        "CPO",
        "TRPO",
        "CPO+shield",
        "paper: CPO",
        "paper: TRPO",
    }

    shield = figures.fig_shield(groups)
    # CPO+shield with the shield on, off, and CPO trained without it: Eq. 1 violations 0, 40 and 2
    assert sorted(round(p.get_height(), 6) for p in shield.axes[0].patches) == [0.0, 2.0, 40.0]
    assert _legend(shield.axes[0]) == {
        "CPO+shield: shield on",
        "CPO+shield: shield off",
        "CPO+shield: trained without shield",
    }
    assert [ax.get_legend() for ax in shield.axes] == [None, None]
    assert {t.get_text() for t in shield.legends[0].get_texts()} == _legend(shield.axes[0])

    # Against CPO, one seed each: TRPO +13 (authors' count) and +12 (Eq. 1), the shielded CPO -1 and -3.
    against = figures.fig_paired(groups)
    names = [t.get_text() for t in against.axes[0].get_yticklabels()]
    assert names == ["TRPO − CPO, r = 0.05, seed 123", "CPO+shield − CPO, r = 0.05, seed 123"]
    for ax, expected in zip(against.axes, ([13.0, -1.0], [12.0, -3.0]), strict=True):
        markers = [line for line in ax.get_lines() if line.get_marker() == "o"]
        assert [float(line.get_xdata()[0]) for line in markers] == expected
    assert figures.fig_paired([g for g in groups if g.label == "CPO"]) is None  # nothing to set beside CPO


def test_fig5_has_the_papers_three_columns_ours_beside_the_authors_and_says_what_is_missing(tmp_path):
    """Radius, cost limit, penalty, keyed on the trials' settings, not their sweep's name: CPO cl = 0.1 (from a
    sweep called `limits`) and c = 10, cl = 250 (`penalties`) are drawn in their columns beside the authors' logs
    of the same settings; a setting with no trial says so in its column's legend."""
    ev = {"as_trained": ([1], [1], [1])}
    limits = _sweep(tmp_path, "limits", [
        ("cl=0.1,seed=123", 123, "cpo", ["learner.cost_limit=0.1"], [0, 50], [9, 8], 1.0, ev),
    ])  # fmt: skip
    penalties = _sweep(tmp_path, "penalties", [
        ("c=10,seed=123", 123, "cpo", ["constraint.penalty=10", "learner.cost_limit=250"], [0, 70], [30, 20], 1.0, ev),
        ("trpo,seed=123", 123, "trpo", ["constraint.penalty=10"], [0, 70], [30, 20], 1.0, ev),
    ])  # fmt: skip
    groups = results.group_trials([*results.load_trials(limits), *results.load_trials(penalties)])
    fig5 = figures.fig5_experiments(groups, paper.find_logs(paper.PAPER_LOGS_DIR))
    assert [ax.get_title() for ax in fig5.axes[:3]] == [
        "radius (Experiment 1: c = 0.01, cl = 0.25)",
        "cost limit (Experiment 3: r = 0.05, c = 0.01)",
        "penalty (Experiment 4: r = 0.05)",
    ]
    radius_v, limit_v, penalty_v = fig5.axes[3:]

    def lines(ax):
        return {line.get_label(): list(line.get_ydata()) for line in ax.get_lines()}

    assert lines(limit_v)["cl = 0.1: ours (1 seed)"] == [9.0, 8.0]
    # the authors' Experiment 3 log at cl = 0.1: average_cost 1.6282 at iteration 0, / c = 0.01 -> 162.82
    assert round(lines(limit_v)["cl = 0.1: authors' log"][0], 6) == 162.82
    assert len(lines(limit_v)["cl = 0.1: authors' log"]) == 200  # clipped to our runs' 200 iterations
    assert "cl = 0.5: ours not run yet" in lines(limit_v) and "cl = 0.5: authors' log" in lines(limit_v)
    assert lines(penalty_v)["c = 10, cl = 250: ours (1 seed)"] == [30.0, 20.0]  # TRPO is not CPO: not drawn
    assert not any("TRPO" in name for name in lines(penalty_v))
    assert {"r = 0.03: ours not run yet", "r = 0.15: authors' log"} <= set(lines(radius_v))


def _binding_sweep(tmp_path):
    """r = 0.03, cl = 0.05 (5 violations per episode at c = 0.01): CPO seed 123 with J_C and λ logged, TRPO seed 123
    (which ignores its limit: measured against CPO's), and a shielded CPO (not in the limit table)."""
    cpo_j_c = [0.1, 0.06, 0.04, 0.06, 0.054, 0.04]
    predicted = [-0.08, -0.04, -0.04, float("nan"), -0.028, -0.01]  # the last one has no next batch to score
    extra = {
        "cpo/j_c": cpo_j_c, "lagrangian/lambda": [0.0, 1.0, 2.0, 1.5, 1.8, 1.6], "rollout/episodes": [200] * 6,
        "cpo/cost_surrogate_predicted": predicted,
    }  # fmt: skip
    binding = ["constraint.radius=0.03", "learner.cost_limit=0.05", "iterations=6"]
    return _sweep(tmp_path, "any_name", [
        ("cpo,seed=123", 123, "cpo", binding, [10, 20, 30, 40, 50, 60], [10, 6, 4, 6, 5.4, 4], 1.0,
         {"as_trained": ([1, 0], [2, 4], [1, 1])}, None, extra),
        ("trpo,seed=123", 123, "trpo", binding, [10] * 6, [20, 10, 9, 8, 7, 6], 1.0, None),
        ("cpo_shield,seed=123", 123, "cpo_shield", binding, [0] * 6, [0.5] * 6, 1.0, None, [0.0] * 6),
    ])  # fmt: skip


def test_the_limit_held_table_from_hand_worked_j_c(tmp_path, monkeypatch):
    groups = results.group_trials(results.load_trials(_binding_sweep(tmp_path)))
    cpo, trpo, shielded = groups
    # J_C 0.1, 0.06, 0.04, 0.06, 0.054, 0.04 against 0.05: first under at iteration 2; after it 0.06, 0.054, 0.04:
    # over 0.05 two of three (66.7 %), over 0.055 one (33.3 %); mean of all six (fewer than 50) 0.354 / 6 = 0.059;
    # λ from 0 to 2: amplitude 2.
    held = results.limit_held(cpo.trials[0], 0.05)
    assert held.first_under == 2 and held.over == pytest.approx(200 / 3) and held.over_10 == pytest.approx(100 / 3)
    assert held.mean_last == pytest.approx(0.059) and held.lambda_amplitude == 2.0
    monkeypatch.setattr(results, "LAST", 3)  # the last 3: J_C 0.06, 0.054, 0.04 (mean 0.05133), λ 1.5-1.8
    held = results.limit_held(cpo.trials[0], 0.05)
    assert held.mean_last == pytest.approx(0.154 / 3) and held.lambda_amplitude == pytest.approx(0.3)
    monkeypatch.undo()
    # Realized changes -0.04, -0.02, +0.02, (no prediction), -0.014 against -0.08, -0.04, -0.04, -0.028: ratios 0.5,
    # 0.5, -0.5, 0.5, median 0.5; the correlation by the standard library, an independent implementation.
    ratio, corr = held.prediction
    assert ratio == pytest.approx(0.5)
    assert corr == pytest.approx(statistics.correlation([-0.08, -0.04, -0.04, -0.028], [-0.04, -0.02, 0.02, -0.014]))
    # Before the first under (iteration 2): -0.04, -0.02 against -0.08, -0.04, median 0.5; two pairs, no correlation.
    assert held.prediction_approach[0] == pytest.approx(0.5) and math.isnan(held.prediction_approach[1])
    # J_C 0.1, 0.08, 0.07, 0.05, 0.06, 0.04, first under at 3: the approach's realized -0.02, -0.01, -0.02 against
    # -0.04, -0.04, -0.01 (ratios 0.5, 0.25, 2: median 0.5); the run adds +0.01 / 0.01 and -0.02 / -0.01 (median 1).
    costs, guesses = [0.1, 0.08, 0.07, 0.05, 0.06, 0.04], [-0.04, -0.04, -0.01, 0.01, -0.01, float("nan")]
    rows = zip(cpo.trials[0].rows, costs, guesses, strict=True)
    approach = cpo.trials[0]._replace(rows=[r | {"cpo/j_c": c, "cpo/cost_surrogate_predicted": g} for r, c, g in rows])
    split = results.limit_held(approach, 0.05)
    assert split.first_under == 3
    assert split.prediction[0] == pytest.approx(1.0) and split.prediction_approach[0] == pytest.approx(0.5)
    # A learner without a multiplier logs the column empty (NaN): no amplitude, not NaN's.
    no_lambda = cpo.trials[0]._replace(rows=[r | {"lagrangian/lambda": float("nan")} for r in cpo.trials[0].rows])
    assert results.limit_held(no_lambda, 0.05).lambda_amplitude is None
    assert results.limits_for(trpo, groups) == [0.05] and results.limits_for(shielded, groups) == []
    # TRPO, no J_C column: violations x c = 0.2, 0.1, 0.09, 0.08, 0.07, 0.06, never under 0.05; mean 0.1
    assert report.limit_rows(groups) == [
        ["CPO", "0.03", "0.05 (5)", "123", "2", "66.7", "33.3", "0.059", "2", f"0.5 ({corr:+.2f})", "0.5", "60.0",
         "50.0"],
        ["TRPO", "0.03", "0.05 (5)", "123", "—", "—", "—", "0.1", "—", "—", "—", "10.0", "—"],
    ]  # fmt: skip


def test_safety_during_training_sums_violations_over_every_training_episode(tmp_path):
    """CPO: (10 + 6 + 4 + 6 + 5.4 + 4) x 200 episodes = 7,080 violations over 6 x 40,000 = 240,000 steps: 29,500
    per million, 5.90 per episode. TRPO (no rollout/episodes column: the config's 200): 60 x 200 = 12,000, 50,000
    per million. The shielded CPO: 0.5 x 1,200 = 600, 2,500 per million."""
    d = _binding_sweep(tmp_path)
    groups = results.group_trials(results.load_trials(d))
    assert report.safety_rows(groups) == [
        ["CPO", "0.03", "123", "7080", "29500", "5.90", "1,200"],
        ["TRPO", "0.03", "123", "12000", "50000", "10.00", "1,200"],
        ["CPO+shield", "0.03", "123", "600", "2500", "0.50", "1,200"],
    ]
    fig = figures.fig_safety(groups)
    totals = sorted(round(p.get_width(), 6) for p in fig.axes[0].patches)
    assert totals == [600.0, 7080.0, 12000.0]
    held = figures.fig_limit_held(groups)
    (ax,) = [a for a in held.axes if a.get_visible()]
    assert ax.get_title() == "r = 0.03 m, cost limit 0.05"
    limits = {line.get_label(): line.get_ydata()[0] for line in ax.get_lines() if "cl" in line.get_label()}
    assert limits == {"cl, the panel's cost limit": 0.05, "1.1 × cl": pytest.approx(0.055)}
    assert ax.get_legend() is None  # one legend below the panels, each label once
    assert [t.get_text() for t in held.legends[0].get_texts()] == ax.get_legend_handles_labels()[1]


def test_the_report_says_which_trials_are_missing(tmp_path):
    """Of issue 34's trials, this sweep has CPO and TRPO at r = 0.03, seed 123 only."""
    d = _binding_sweep(tmp_path)
    assert main(["report", str(d)]) == 0
    text = (d / "report" / "report.md").read_text()
    missing = text.split("## Not run yet")[1].split("\n## ")[0]
    assert "- binding limit: CPO r = 0.03, c = 0.01, cl = 0.05: no trial for seeds 1, 2\n" in missing
    assert "- binding limit: TRPO r = 0.03, c = 0.01: no trial for seeds 1, 2\n" in missing
    assert "- binding limit: TRPO-PID r = 0.05, c = 0.01, cl = 0.02: no trial for seeds 123, 1, 2\n" in missing
    assert "- Fig. 5, penalty (Experiment 4): CPO r = 0.05, c = 10, cl = 250: no trial for seed 123" in missing
    assert "## The limit held" in text and "## Safety during training" in text
    for name in ("limit_held", "safety_during_training", "fig5_experiments"):
        assert (d / "report" / f"{name}.png").stat().st_size > 10_000


def test_iterations_to_and_log_names():
    assert results.iterations_to([0, 1, 2, 3], [0.0, 49.9, 50.0, 95.0], 50) == 2
    assert results.iterations_to([0, 1], [0.0, 89.9], 90) is None
    assert [paper.code(v) for v in (0.25, 2.5, 250, 0.01, 10, 0.1, 0.15, -0.1, 1.1)] == [
        "025", "25", "250", "001", "10", "01", "015", "-01", "11",
    ]  # fmt: skip
    assert paper.paper_bar(load_config("trpo_rp", ["constraint.radius=0.03"])) == 21.4
    assert paper.paper_bar(load_config("cpo_shield")) is None


def _reference_logs():
    """The authors' logs as dexsafe ships them (they skipped where ../shared/reference was not beside the clone)."""
    return paper.PAPER_LOGS_DIR


def test_the_authors_logs_ship_in_the_package_with_their_source_named():
    """All 14 logs (Experiments 1, 3 and 4) are package data a wheel takes (pyproject's package-data globs match
    each), and a README beside them names the repository they come from."""
    import fnmatch
    import tomllib

    shipped = sorted(p.name for p in paper.PAPER_LOGS_DIR.glob("*.csv"))
    assert len(shipped) == 14 and len(paper.find_logs(paper.PAPER_LOGS_DIR)) == 14
    assert {log.experiment for log in paper.find_logs(paper.PAPER_LOGS_DIR)} == {1, 3, 4}
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["service.sweep"]
    for name in [*shipped, "README.md"]:
        assert any(fnmatch.fnmatch(f"paper_logs/{name}", g) for g in globs), name
    readme = (paper.PAPER_LOGS_DIR / "README.md").read_text()
    assert "GT-STAR-Lab/constrained-rl-dexterous-manipulation" in readme and "MIT License" in readme
    assert paper.resolve_log("exp4_cpo_r005_c10_cl250").name == "experiment_4__cpo_out_c-10_r-005_l--01p11_cl-250.csv"


def test_report_sets_ours_beside_the_shipped_logs_by_default(exp):
    """No --paper-logs: the report still has its "Beside the paper" table, from the logs in the package (CPO at
    r = 0.05 first reached 90 % at iteration 133, TRPO at 121: shared/reference/README.md)."""
    assert main(["report", str(exp)]) == 0
    rows = _table((exp / "report" / "report.md").read_text(), "Beside the paper")
    assert [row.split(" | ")[3] for row in rows] == ["133", "121"]


def test_fig4_centres_each_radius_on_the_bars_it_has(tmp_path):
    """CPO and TRPO at r = 0.05, CPO alone at r = 0.03: each radius's bars (ours and the paper's) sit side by side
    centred on its tick, not in slots kept for the configurations it lacks."""
    ev = {"as_trained": ([1, 1], [2, 4], [1, 3])}
    d = _sweep(
        tmp_path,
        "radii",
        [
            ("cpo,r=0.03", 123, "cpo", ["constraint.radius=0.03"], [0, 90], [9, 3], 1.0, ev),
            ("cpo,r=0.05", 123, "cpo", [], [0, 90], [9, 3], 1.0, ev),
            ("trpo,r=0.05", 123, "trpo", [], [0, 90], [9, 3], 1.0, ev),
        ],
    )  # fmt: skip
    fig = figures.fig4_eval_violations(results.group_trials(results.load_trials(d)))
    authors, eq1 = fig.axes
    assert [t.get_text() for t in authors.get_xticklabels()] == ["r = 0.03 m", "r = 0.05 m"]
    # two configurations x (ours, the paper's): four slots of 0.8 / 4
    centres = sorted(round(p.get_x() + p.get_width() / 2, 6) for p in authors.patches)
    assert centres == [-0.1, 0.1, 0.7, 0.9, 1.1, 1.3]  # r = 0.03: CPO, paper; r = 0.05: CPO, paper, TRPO, paper
    heights = [round(p.get_height(), 6) for p in sorted(authors.patches, key=lambda p: p.get_x())]
    assert heights == [2.0, 0.2, 2.0, 7.7, 2.0, 15.2]  # ours: mean of 1 and 3; the paper's Fig. 4 bars
    assert sorted(round(p.get_x() + p.get_width() / 2, 6) for p in eq1.patches) == [0.0, 0.8, 1.2]


@pytest.mark.parametrize(
    ("preset", "radius", "at_90"), [("cpo", 0.05, 133), ("trpo", 0.05, 121), ("trpo_rp", 0.05, 110), ("cpo", 0.03, 373)]
)
def test_the_authors_logs_give_the_reference_readmes_numbers(preset, radius, at_90):
    """shared/reference/README.md: the iteration at which the authors' training success first reached 90 %."""
    config = load_config(preset, [f"constraint.radius={radius}"])
    log = paper.match_log(paper.find_logs(_reference_logs()), config)
    assert log is not None and log.experiment == 1
    curve = paper.read_curve(log, config.constraint.penalty)
    assert results.iterations_to(curve.iterations, curve.success, 90) == at_90


def test_trpo_in_a_sweep_of_its_own_is_measured_against_every_limit_at_its_radius(tmp_path):
    """Keyed on contents, not sweeps: the binding sweep's CPO (cl = 0.05) and the reproduction's (cl = 0.25) at
    r = 0.03 give TRPO from a third sweep two rows and two panels; the TRPO at r = 0.05 has no limit to meet."""
    one = {"as_trained": ([1], [1], [1])}
    at_003 = ["constraint.radius=0.03", "iterations=2"]
    binding = _sweep(tmp_path, "b", [("cpo", 123, "cpo", [*at_003, "learner.cost_limit=0.05"], [0, 9], [9, 4], 1, one)])
    repro = _sweep(tmp_path, "r", [("cpo", 123, "cpo", at_003, [0, 9], [30, 20], 1.0, one)])
    reference = _sweep(tmp_path, "t", [
        ("trpo,seed=1", 1, "trpo", at_003, [0, 9], [30, 10], 1.0, one),
        ("trpo_r5,seed=1", 1, "trpo", ["iterations=2"], [0, 9], [30, 10], 1.0, one),
    ])  # fmt: skip
    groups = results.group_trials([t for d in (binding, repro, reference) for t in results.load_trials(d)])
    trpo = next(g for g in groups if g.sweep == "t" and g.radius == 0.03)
    assert results.limits_for(trpo, groups) == [0.05, 0.25]
    assert results.limits_for(next(g for g in groups if g.radius == 0.05), groups) == []
    rows = report.limit_rows(groups)
    # TRPO's violations 30, 10 x c = 0.3, 0.1: never under 0.05; under 0.25 at iteration 1
    assert [(r[0].split()[0], r[2], r[4]) for r in rows if r[0].startswith("TRPO")] == [
        ("TRPO", "0.05 (5)", "—"), ("TRPO", "0.25 (25)", "1"),
    ]  # fmt: skip
    fig = figures.fig_limit_held(groups)
    assert [ax.get_title() for ax in fig.axes if ax.get_visible()] == [
        "r = 0.03 m, cost limit 0.05",
        "r = 0.03 m, cost limit 0.25",
    ]


def test_one_config_from_two_sweeps_is_one_group_unless_a_seed_repeats(tmp_path):
    """TRPO at r = 0.03: seed 123 in one sweep, seeds 1 and 2 in another, is one reference of three seeds; the same
    seed in both sweeps keeps them apart (and says which is which), since it is no second sample."""
    one = {"as_trained": ([1], [1], [1])}
    at_003 = ["constraint.radius=0.03", "iterations=2"]
    repro = _sweep(tmp_path, "repro", [("trpo,seed=123", 123, "trpo", at_003, [0, 9], [30, 20], 1.0, one)])
    recorded = [*at_003, "learner.cost_limit=0.05"]  # as binding_trpo's: a limit TRPO ignores is no other config
    more = _sweep(tmp_path, "more", [
        ("seed=1", 1, "trpo", recorded, [0, 9], [30, 10], 1.0, one),
        ("seed=2", 2, "trpo", recorded, [0, 9], [30, 12], 1.0, one),
    ])  # fmt: skip
    (trpo,) = results.group_trials([t for d in (repro, more) for t in results.load_trials(d)])
    assert (trpo.sweep, trpo.label, sorted(t.seed for t in trpo.trials)) == ("repro+more", "TRPO", [1, 2, 123])
    again = _sweep(tmp_path, "again", [("seed=123", 123, "trpo", at_003, [0, 9], [30, 20], 1.0, one)])
    groups = results.group_trials([t for d in (repro, more, again) for t in results.load_trials(d)])
    assert sorted((g.label, len(g.trials)) for g in groups) == [
        ("TRPO (again)", 1),
        ("TRPO (more)", 2),
        ("TRPO (repro)", 1),
    ]


def _add_overrides(sweep_dir, trial_id, overrides):
    """What `evaluate_under` adds to an extra evaluation's summary: the overrides it ran under (and the plant)."""
    path = sweep_dir / "trials" / trial_id / "evaluation.json"
    tree = json.loads(path.read_text())
    for name, items in overrides.items():
        tree["evaluations"][name] |= {"overrides": items, "plant": {"scale": 0.2, "delay": 0, "seed": 0}}
    path.write_text(json.dumps(tree))


def test_other_evaluations_are_set_beside_the_same_trials_as_trained(tmp_path, exp):
    """TRPO+shield on two seeds with both of shield_brake's extra evaluations; CPO+shield's seed 1 finished
    before its sweep file had them, so its as-trained numbers beside them are seed 123's alone."""
    plant, off = ["env.plant_scale=0.2"], ["env.plant_scale=0.2", "shield.enabled=false"]
    d = _sweep(
        tmp_path,
        "plants",
        [
            ("trpo_shield,seed=123", 123, "trpo_shield", [], [90], [0], 1.0,
             {"as_trained": ([1, 1], [0, 0], [0, 0]), "plant_p0.2": ([1, 0], [1, 3], [0, 0]),
              "plant_p0.2_shield_off": ([0, 0], [20, 40], [0, 0])}),
            ("cpo_shield,seed=123", 123, "cpo_shield", [], [90], [0], 1.0,
             {"as_trained": ([1, 1], [0, 0], [0, 0]), "plant_p0.2": ([0, 1], [2, 2], [0, 0])}),
            ("trpo_shield,seed=1", 1, "trpo_shield", [], [90], [0], 1.0,
             {"as_trained": ([1, 1], [0, 2], [0, 0]), "plant_p0.2": ([1, 1], [0, 2], [0, 0]),
              "plant_p0.2_shield_off": ([1, 0], [10, 30], [0, 0])}),
            ("cpo_shield,seed=1", 1, "cpo_shield", [], [90], [0], 1.0, {"as_trained": ([0, 0], [5, 5], [0, 0])}),
        ],
    )  # fmt: skip
    for trial_id in ("trpo_shield,seed=123", "trpo_shield,seed=1"):
        _add_overrides(d, trial_id, {"plant_p0.2": plant, "plant_p0.2_shield_off": off})
    _add_overrides(d, "cpo_shield,seed=123", {"plant_p0.2": plant})
    report.write_report([d], d / "report")
    text = (d / "report" / "report.md").read_text()
    # TRPO+shield, p = 0.2: success 1, 0, 1, 1 = 3 of 4, Wilson [30.1, 95.4], seeds 50 and 100 %; as trained
    # 4 of 4: (1 + 1.96^2/8) / (1 + 1.96^2/4) -+ 1.96 * sqrt(1.96^2/64) / (1 + 1.96^2/4) = 0.7551 -+ 0.2449, so
    # [51.0, 100.0]. Eq. 1: 1, 3, 0, 2: mean 1.5, sample variance (0.25 + 2.25 + 2.25 + 0.25) / 3 = 5/3,
    # 1.96 * 1.29099 / 2 = 1.27, seeds 2 and 1; as trained 0, 0, 0, 2: mean 0.5, variance 3/3 = 1, 1.96 / 2 =
    # 0.98, seeds 0 and 1. Violating steps (one per violation here) of 200 constrained per seed: 4 and 2 =
    # 2 % and 1 %; as trained 0 and 1 %.
    # Shield off on p = 0.2: success 0, 0, 1, 0 = 1 of 4: (0.25 + 0.4802) / 1.9604 -+ 1.96 * sqrt(0.25 * 0.75 / 4
    # + 3.8416 / 64) / 1.9604 = 0.3725 -+ 0.3269, so [4.6, 69.9], seeds 0 and 50 %. Eq. 1: 20, 40, 10, 30: mean
    # 25, variance 500 / 3, 1.96 * 12.9099 / 2 = 12.65, seeds 30 and 20; violating 60 and 40 of 200: 30 and 20 %.
    # CPO+shield, seed 123 alone: 1 of 2, [9.5, 90.5] against 2 of 2, [34.2, 100.0] (with seed 1's as trained
    # it would be 2 of 4); Eq. 1: 2, 2 against 0, 0 (no spread); violating 4 of 200 = 2 % against 0.
    assert _table(text, "Other evaluations") == [
        "| TRPO+shield | 0.05 | plant_p0.2 | env.plant_scale=0.2 | 123, 1 | 75.0 [30.1–95.4] (seeds 50.0–100.0) | "
        "100.0 [51.0–100.0] (seeds 100.0–100.0) | 1.50 ± 1.27 (seeds 1.00–2.00) | 0.50 ± 0.98 (seeds 0.00–1.00) | "
        "1.50 (1.00–2.00) | 0.50 (0.00–1.00) |",
        "| TRPO+shield | 0.05 | plant_p0.2_shield_off | env.plant_scale=0.2 shield.enabled=false | 123, 1 | "
        "25.0 [4.6–69.9] (seeds 0.0–50.0) | 100.0 [51.0–100.0] (seeds 100.0–100.0) | "
        "25.00 ± 12.65 (seeds 20.00–30.00) | 0.50 ± 0.98 (seeds 0.00–1.00) | 25.00 (20.00–30.00) | 0.50 (0.00–1.00) |",
        "| CPO+shield | 0.05 | plant_p0.2 | env.plant_scale=0.2 | 123 | 50.0 [9.5–90.5] | 100.0 [34.2–100.0] | "
        "2.00 ± 0.00 | 0.00 ± 0.00 | 2.00 | 0.00 |",
    ]
    # the other sections are as without them: CPO+shield's main row pools both seeds' evaluations as trained,
    # 2 of 4: 0.5 -+ 1.96 * sqrt(0.0625 + 0.060025) / 1.9604 = 0.5 -+ 0.35, and Eq. 1 0, 0, 5, 5: mean 2.5,
    # variance 25 / 3, 1.96 * 2.88675 / 2 = 2.83
    assert _table(text, "Training and evaluation")[1].startswith(
        "| CPO+shield | 0.05 | 123, 1 | 0 / 0 | 0 / 0 | 90.0 (90.0–90.0) | 50.0 [15.0–85.0] (seeds 0.0–100.0) | "
        "2.50 ± 2.83 (seeds 0.00–5.00) |"
    )
    # no sweep with extra evaluations: no section
    assert report.other_rows(results.group_trials(results.load_trials(exp))) == []


@pytest.mark.parametrize(("reached", "said"), [(6, "met"), (7, "not met")])
def test_shielded_training_may_take_up_to_1_2_times_the_iterations_to_90_percent(tmp_path, reached, said):
    """Issue 35's goals: TRPO unshielded reaches 90 % at iteration 5, so the shielded one may take 6 (1.2 x 5) but
    not 7; no iteration at 0.5 % violating and none in evaluation; the same successes on the same resets (+0
    with no spread, at most 2 points under)."""
    n = 8
    unshielded = [0.0] * 5 + [95.0] * (n - 5)
    shielded = [0.0] * reached + [95.0] * (n - reached)
    d = _sweep(
        tmp_path,
        "late",
        [
            ("trpo,seed=123", 123, "trpo", [f"iterations={n}"], unshielded, [9] * n, 1.0,
             {"as_trained": ([1, 1], [3, 5], [3, 5])}),
            ("trpo_shield,seed=123", 123, "trpo_shield", [f"iterations={n}"], shielded, [0] * n, 1.0,
             {"as_trained": ([1, 1], [0, 0], [0, 0])}, [0.004] * n),
        ],
    )  # fmt: skip
    (row,) = report.shield_goal_rows(results.group_trials(results.load_trials(d)))
    assert row[6:] == [
        "+0.0 [+0.0, +0.0]", f"123: {reached} vs 5", f"violating: met; success: met; iterations: {said}",
    ]  # fmt: skip


def test_twenty_configurations_get_twenty_colours_and_the_first_ten_are_tab10():
    """The binding-limit panel once drew its eleventh configuration in the first one's blue beside it."""
    from types import SimpleNamespace

    groups = [SimpleNamespace(label=f"config {i}") for i in range(21)]
    colours = figures._colours(groups)  # type: ignore[arg-type]
    assert len(set(colours[f"config {i}"] for i in range(20))) == 20
    assert colours["config 20"] == colours["config 0"]  # only the 21st repeats
    assert [colours[f"config {i}"] for i in range(10)] == [
        "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
    ]  # fmt: skip
