"""The figures the command line draws now live in `service.figures` (below the CLI and the sweep report, which
both take them from there); these names stay importable from here for older callers."""

from service.figures.run import (
    draw_training_curves,
    eval_figure,
    plot_eval,
    plot_training_curves,
    run_title,
    training_figure,
)
from service.figures.trace import plot_shield_trace

__all__ = [
    "draw_training_curves",
    "eval_figure",
    "plot_eval",
    "plot_shield_trace",
    "plot_training_curves",
    "run_title",
    "training_figure",
]
