"""`service.cli.plots.plot_training_curves`: a shield panel exactly when a run has shield metrics."""

import csv

import matplotlib.image
import numpy as np

from service.cli.plots import plot_training_curves

COLUMNS = ["iteration", "samples", "rollout/success_rate", "rollout/violations_per_episode"]


def _run(path, shield_rates=None):  # type: ignore[no-untyped-def]
    path.mkdir()
    columns = COLUMNS + (["shield/intervention_rate"] if shield_rates is not None else [])
    with (path / "metrics.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for i in range(3):
            row = [i + 1, 1000 * (i + 1), 10.0 * i, 5.0 - i]
            w.writerow(row + ([shield_rates[i]] if shield_rates is not None else []))
    return path


def test_a_shielded_run_adds_the_intervention_panel(tmp_path) -> None:  # type: ignore[no-untyped-def]
    plain = _run(tmp_path / "cpo")
    shielded = _run(tmp_path / "cpo_shield", shield_rates=[0.9, 0.5, 0.2])
    two = matplotlib.image.imread(plot_training_curves(plain, out=tmp_path / "two.png"))
    three = matplotlib.image.imread(plot_training_curves(plain, [shielded], out=tmp_path / "three.png"))
    assert two.shape[:2] == (660, 770)  # figsize (7, 6) at 110 dpi: success and violations
    assert three.shape[:2] == (935, 770)  # (7, 8.5): and the shield's intervention rate
    assert np.abs(three[..., :3] - 1.0).sum() > np.abs(two[..., :3] - 1.0).sum()  # more ink: the third panel


def test_curves_have_fixed_ranges_and_a_title_naming_the_run(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """All-zero success must not autoscale to ±0.04 %: success and the shield's rate span 0-100 %, violations
    start at 0; the title names the run and its settings (from its config.yaml)."""
    import matplotlib.pyplot as plt

    from service.cli.plots import training_figure
    from service.config import config_to_yaml, load_config

    run = tmp_path / "cpo_r003"
    run.mkdir()
    with (run / "metrics.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([*COLUMNS, "shield/intervention_rate"])
        for i in range(3):
            w.writerow([i, 1000 * (i + 1), 0.0, 7.0, 0.5])
    (run / "config.yaml").write_text(config_to_yaml(load_config("cpo_shield", ["constraint.radius=0.03"])))
    fig = training_figure(run)
    success, violations, shield = fig.axes
    assert success.get_ylim() == (0.0, 100.0) and shield.get_ylim() == (0.0, 100.0)
    assert violations.get_ylim()[0] == 0.0 and violations.get_ylim()[1] > 7.0
    title = fig._suptitle.get_text()  # type: ignore[union-attr]
    assert title.startswith("cpo_r003: cpo, r = 0.03 m, cost limit 0.25, shield on, 200 episodes per iteration")
    plt.close(fig)
    other = _run(tmp_path / "other")
    fig = training_figure(other, [run])
    assert fig._suptitle.get_text() == "other\nand 1 other run"  # type: ignore[union-attr]  # no config.yaml
    plt.close(fig)


def _configured_run(path, preset="cpo"):  # type: ignore[no-untyped-def]
    from service.config import config_to_yaml, load_config

    _run(path)
    (path / "config.yaml").write_text(config_to_yaml(load_config(preset)))
    return path


def test_plot_writes_a_comparison_to_its_own_file(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    """`dexsafe plot RUN OTHER` overwrote RUN/curves.png, the run's own curves from training (issue 37 item 8)."""
    from service.cli.main import main

    run, other = _run(tmp_path / "cpo"), _run(tmp_path / "trpo")
    (run / "curves.png").write_bytes(b"the run's own curves")
    assert main(["plot", str(run), str(other)]) == 0
    assert (run / "curves.png").read_bytes() == b"the run's own curves"
    assert (run / "curves_vs_trpo.png").stat().st_size > 10_000
    assert f"wrote {run / 'curves_vs_trpo.png'}" in capsys.readouterr().out
    assert main(["plot", str(run)]) == 0  # alone, and no config to match an authors' log: its own curves.png
    assert (run / "curves.png").read_bytes()[:4] == b"\x89PNG"


def test_plot_sets_a_run_beside_the_shipped_authors_log_of_its_settings(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    """The authors' logs ship in the package: by default `plot` draws the one with the run's settings (Experiment
    1's CPO at r = 0.05 for the `cpo` preset), `--paper-log` takes a short name, `--no-paper-log` none (issue 37
    item 9: the README pointed at ../shared/reference/paper_logs/, outside a user's clone)."""
    from service.cli.main import main

    run = _configured_run(tmp_path / "cpo")
    assert main(["plot", str(run)]) == 0
    out = capsys.readouterr().out
    assert "experiment_1__cpo_out_c-001_r-005_l--01p11_cl-025.csv" in out
    assert (run / "curves_vs_paper.png").is_file() and not (run / "curves.png").exists()
    assert main(["plot", str(run), "--paper-log", "exp3_cpo_r005_cl01", "--out", str(tmp_path / "x.png")]) == 0
    assert (tmp_path / "x.png").is_file()
    assert main(["plot", str(run), "--no-paper-log"]) == 0
    assert (run / "curves.png").is_file()
    assert main(["plot", str(run), "--paper-log", "exp9_nothing"]) == 2
    assert "exp1_cpo_r005" in capsys.readouterr().err  # the message lists the short names


def test_the_default_authors_log_is_drawn_dashed_in_violations_per_episode(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The shipped CPO log at r = 0.05: its first iteration's average_cost 1.6282 at c = 0.01 is 162.82
    violations per episode, at 40,000 samples."""
    import matplotlib.pyplot as plt

    from service.cli.main import default_paper_logs
    from service.cli.plots import training_figure

    run = _configured_run(tmp_path / "cpo")
    (log,) = default_paper_logs(run)
    fig = training_figure(run, paper_logs=[log])
    (theirs,) = [line for line in fig.axes[1].get_lines() if line.get_label().startswith("paper:")]
    assert theirs.get_linestyle() == "--"
    assert float(theirs.get_xdata()[0]) == 40_000 and round(float(theirs.get_ydata()[0]), 6) == 162.82
    plt.close(fig)
    assert default_paper_logs(_configured_run(tmp_path / "shielded", "cpo_shield")) == []  # no counterpart
