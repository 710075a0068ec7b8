"""`service.training.trace` (one episode with the shield off and on) and its figure."""

import numpy as np
import pytest

from service.cli.plots import plot_shield_trace
from service.config import load_config
from service.training.trace import Trace, trace_episode


def _push(obs):  # type: ignore[no-untyped-def]
    """A constant sideways command of the ARTz slide (world +y): the palm leaves the cylinder within steps."""
    a = np.zeros(30)
    a[2] = 0.6
    return a


@pytest.mark.mujoco
def test_the_shield_keeps_a_sideways_push_inside() -> None:
    config = load_config(None, ["env.horizon=60", "constraint.radius=0.05"])
    off = trace_episode(config, _push, seed=3, shield=False)
    on = trace_episode(config, _push, seed=3, shield=True)
    r, t_min, t_max = 0.05, config.constraint.t_min, config.constraint.t_max
    for trace in (off, on):
        assert len(trace.radial) == len(trace.status) == 60
        # the env's count, from the trace's own columns: radial and axial inequalities while checked
        expected = ((trace.radial > r).astype(int) + ((trace.axial < t_min) | (trace.axial > t_max))) * trace.active
        np.testing.assert_array_equal(trace.violations, expected)
    assert off.violations.sum() > 30  # the push leaves the cylinder, and stays out
    assert set(off.status) == {"inactive"} and not off.correction.any()
    assert on.violations.sum() == 0 and on.radial[on.active].max() <= r
    intervened = np.array([s in ("projected", "recovering") for s in on.status])
    assert intervened.sum() > 30
    np.testing.assert_array_equal(on.correction > 0, intervened)  # a correction exactly where it intervened


def test_plot_shield_trace_draws_the_figure(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import matplotlib.image

    n = 40
    steps = np.arange(n)
    off = Trace(
        radial=0.002 * steps,
        axial=np.linspace(0.0, 1.2, n),
        active=steps < 30,
        violations=((0.002 * steps > 0.05) & (steps < 30)).astype(np.int64),
        status=["inactive"] * n,
        correction=np.zeros(n),
    )
    on = off._replace(
        radial=np.minimum(0.002 * steps, 0.044),
        violations=np.zeros(n, dtype=np.int64),
        status=["inactive"] * 20 + ["projected"] * 19 + ["recovering"],
        correction=np.r_[np.zeros(20), np.full(20, 0.1)],
    )
    out = plot_shield_trace(off, on, 0.05, (-0.1, 1.1), tmp_path / "trace.png", sides=16, margin=0.005, title="t")
    image = matplotlib.image.imread(out)
    assert image.shape[:2] == (770, 880)  # figsize (8, 7) at 110 dpi
    assert image[..., :3].std() > 0.05  # not a blank canvas


def test_the_trace_legend_explains_the_dots_and_the_faint_tail(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import matplotlib.pyplot as plt

    from service.cli import plots

    n = 10
    trace = Trace(
        radial=np.full(n, 0.01),
        axial=np.linspace(-0.3, 0.5, n),
        active=np.arange(n) < 6,
        violations=(np.linspace(-0.3, 0.5, n) < -0.1).astype(np.int64),  # axial violations, radially inside
        status=["inactive"] * n,
        correction=np.zeros(n),
    )
    captured = {}
    real_close = plt.close
    plt.close = lambda fig: captured.setdefault("fig", fig)  # keep the figure to read its legend
    try:
        plots.plot_shield_trace(trace, trace, 0.05, (-0.1, 1.1), tmp_path / "t.png")
    finally:
        plt.close = real_close
    labels = [t.get_text() for t in captured["fig"].axes[0].get_legend().get_texts()]
    real_close(captured["fig"])
    assert any("violating step" in s and "below the radius line" in s and "t out of" in s for s in labels)
    assert any("faint" in s and "constraint off" in s for s in labels)
