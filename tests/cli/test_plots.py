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
