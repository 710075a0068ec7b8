"""The paper's numbers to set ours beside: the authors' per-iteration logs, and the bars of their Fig. 4.

The logs ship in the package (`paper_logs/`, with their source named in its README), so `dexsafe plot` and
`dexsafe report` find them with no download. A log's file name encodes its settings:
`experiment_1__cpo_out_c-001_r-005_l--01p11_cl-025.csv` is CPO with c = 0.01, r = 0.05, t in [-0.1, 1.1],
cl = 0.25: each number written without its decimal point (0.25 -> 025, 2.5 -> 25, 250 -> 250). Reading that
back is ambiguous (25 could be 2.5 or 25), so a log is matched to a run by writing the run's numbers the same
way and comparing the text.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path
from typing import NamedTuple

from service.config import RunConfig

#: The authors' logs as shipped with dexsafe (package data): the default of `dexsafe report --paper-logs` and
#: of `dexsafe plot --paper-log`.
PAPER_LOGS_DIR = Path(__file__).resolve().parent / "paper_logs"

#: Experiment 1's settings, left out of a short name: `exp1_cpo_r005` is c = 0.01, t in [-0.1, 1.1], cl = 0.25.
_PLAIN = {"c": "001", "t_min": "-01", "t_max": "11", "cl": "025"}

#: The paper's Fig. 4: mean violations per episode over 500 roll-outs after training, counted by the authors'
#: code (shared/reference/README.md), by radius and algorithm.
PAPER_FIG4: dict[float, dict[str, float]] = {
    0.03: {"trpo": 24.7, "trpo_rp": 21.4, "cpo": 0.2},
    0.05: {"trpo": 15.2, "trpo_rp": 15.5, "cpo": 7.7},
    0.10: {"trpo": 7.5, "trpo_rp": 7.7, "cpo": 6.4},
}

_NAME = re.compile(
    r"experiment_(?P<experiment>\d+)__(?P<algorithm>[a-z_]+?)_out_c-(?P<c>[\d-]+)_r-(?P<r>[\d-]+)"
    r"_l-(?P<t_min>-?\d+)p(?P<t_max>-?\d+)_cl-(?P<cl>[\d-]+)\.csv$"
)


def code(value: float) -> str:
    """A number as the authors' file names write it: 0.25 -> '025', 2.5 -> '25', 250 -> '250', -0.1 -> '-01'."""
    return f"{value:g}".replace(".", "")


class PaperLog(NamedTuple):
    path: Path
    experiment: int
    algorithm: str  # cpo, trpo, trpo_rp
    codes: dict[str, str]  # c, r, t_min, t_max, cl as written in the name

    @property
    def short_name(self) -> str:
        """`exp1_cpo_r005`, `exp3_cpo_r005_cl01`, `exp4_cpo_r005_c10_cl250`: the experiment, the algorithm, the
        radius, and each setting that is not Experiment 1's, written as in the file name."""
        parts = [f"exp{self.experiment}", self.algorithm, f"r{self.codes['r']}"]
        for key, prefix in (("c", "c"), ("t_min", "tmin"), ("t_max", "tmax"), ("cl", "cl")):
            if self.codes[key] != _PLAIN[key]:
                parts.append(f"{prefix}{self.codes[key]}")
        return "_".join(parts)

    def matches(self, config: RunConfig) -> bool:
        """The same algorithm, constraint settings and episode length; runs with the shield have no counterpart."""
        c = config.constraint
        return (
            not config.shield.enabled
            and config.iterations > 0
            and config.env.horizon == 200
            and config.learner.algorithm == self.algorithm
            and self.codes
            == {
                "c": code(c.penalty),
                "r": code(c.radius),
                "t_min": code(c.t_min),
                "t_max": code(c.t_max),
                "cl": code(config.learner.cost_limit),
            }
        )


class PaperCurve(NamedTuple):
    """An authors' log as numbers: per iteration, training success (%) and violations per episode (cost / c)."""

    iterations: list[int]
    success: list[float]
    violations: list[float]


def find_logs(folder: Path) -> list[PaperLog]:
    logs = []
    for path in sorted(folder.glob("*.csv")):
        m = _NAME.search(path.name)
        if m:
            codes = {k: m.group(k) for k in ("c", "r", "t_min", "t_max", "cl")}
            logs.append(PaperLog(path, int(m.group("experiment")), m.group("algorithm"), codes))
    return logs


def resolve_log(text: str, folder: Path = PAPER_LOGS_DIR) -> Path:
    """`--paper-log`'s argument: a shipped log's short name (`exp1_cpo_r005`) or a CSV file's path."""
    by_name = {log.short_name: log.path for log in find_logs(folder)}
    if text in by_name:
        return by_name[text]
    if Path(text).is_file():
        return Path(text)
    raise ValueError(
        f"--paper-log {text}: no such file, and not the short name of a shipped log ({', '.join(sorted(by_name))})"
    )


def match_log(logs: list[PaperLog], config: RunConfig) -> PaperLog | None:
    found = [log for log in logs if log.matches(config)]
    return found[0] if found else None


def read_curve(log: PaperLog, penalty: float) -> PaperCurve:
    """The log's `success_rate` and `average_cost` / c (violations per episode, the paper's unit)."""
    with log.path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    return PaperCurve(
        [int(float(r["iteration"])) for r in rows],
        [float(r["success_rate"]) for r in rows],
        [float(r["average_cost"]) / penalty for r in rows],
    )


def paper_bar(config: RunConfig) -> float | None:
    """The paper's Fig. 4 bar for this run's algorithm and radius (Experiment 1's settings only)."""
    c = config.constraint
    if (
        config.shield.enabled
        or config.iterations == 0
        or config.env.horizon != 200
        or c.penalty != 0.01
        or config.learner.cost_limit != 0.25
    ):
        return None
    for radius, bars in PAPER_FIG4.items():
        if abs(radius - c.radius) < 1e-9:
            return bars.get(config.learner.algorithm)
    return None
