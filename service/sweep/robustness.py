"""The shield on plants that differ from its model (issue 35): `benchmarks/bench_robustness.py`'s rows as the
report's table, goals and figure.

A row of the benchmark is one shield setting (`off`, or a named shield) on one cell: a policy at a radius, on
plants perturbed by p (every mass, inertia, damping, armature and servo gain scaled in [1 - p, 1 + p]) with
commands applied k steps late. Every setting of a cell met the same plants, resets and (for random actions) the
same actions, so a shield row is read against the `off` row of its cell.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from service.training.stats import difference_ci95

#: Issue 35's goals on perturbed plants: the three settings they are asked for, where the shield on its nominal
#: model keeps the violating share of constrained steps under 0.5 % for every policy, and a trained policy's
#: success within 5 points of its success unshielded; on a trained policy that stays inside unshielded (under
#: 0.5 % violating without the shield), the shield changes at most 10 % of constrained steps. Other settings
#: (p = 0.3, two steps of delay) are how it degrades: reported, no goal.
GOAL_SETTINGS = frozenset({(0.2, 0), (0.0, 1), (0.2, 1)})
VIOLATING_GOAL = 0.5  # % of constrained steps
SUCCESS_GOAL = -5.0  # points, shield on minus off
CHANGED_GOAL = 10.0  # % of constrained steps

OFF = "off"
_KEYS = ("policy", "radius", "p", "k", "shield", "episodes", "success", "constrained", "violating", "changed",
         "correction_sum", "correction_max")  # fmt: skip


class Cell(NamedTuple):
    """One shield setting on one (policy, radius, p, k), beside the shield off on the same plants and resets."""

    policy: str
    radius: float
    p: float
    k: int
    shield: str
    on: dict[str, Any]
    off: dict[str, Any]

    @property
    def kind(self) -> str:
        """`random`, `bc` (the behaviour-cloned start) or `trained`."""
        return self.policy if self.policy in ("random", "bc") else "trained"

    @property
    def name(self) -> str:
        """The policy as the report names it: a trained run's directory without its sweep."""
        return {"random": "random actions", "bc": "BC start"}.get(self.policy, self.policy.rsplit("/", 1)[-1])

    @property
    def where(self) -> str:
        return f"{self.name}, r = {self.radius:g}, p = {self.p:g}, k = {self.k}"

    @property
    def in_goal(self) -> bool:
        return (self.p, self.k) in GOAL_SETTINGS

    @property
    def degradation(self) -> bool:
        """A setting beyond the goals' (p > 0.2 or k > 1): how the shield degrades, reported without a goal."""
        return self.p > 0.2 or self.k > 1

    @property
    def setting(self) -> str:
        """The plant setting as the table names it, degradation settings and the others without a goal (the
        nominal plant, p = 0.1) marked so."""
        mark = "" if self.in_goal else " (degradation)" if self.degradation else " (no goal)"
        return f"p = {self.p:g}, k = {self.k}{mark}"


def violating_pct(row: dict[str, Any]) -> float:
    return 100.0 * row["violating"] / row["constrained"] if row["constrained"] else math.nan


def changed_pct(row: dict[str, Any]) -> float:
    return 100.0 * row["changed"] / row["constrained"] if row["constrained"] else math.nan


def success_pct(row: dict[str, Any]) -> float:
    return 100.0 * row["success"] / row["episodes"] if row["episodes"] else math.nan


def success_difference(cell: Cell) -> tuple[float, float, float]:
    """Success with the shield minus without, in points, with its 95 % interval."""
    d, lo, hi = difference_ci95(cell.on["success"], cell.on["episodes"], cell.off["success"], cell.off["episodes"])
    return 100 * d, 100 * lo, 100 * hi


def _rows_of(path: Path) -> list[dict[str, Any]]:
    try:
        rows = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a robustness benchmark's JSON ({e})") from None
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise ValueError(f"{path}: expected a list of rows, as bench_robustness.py --json writes")
    for i, row in enumerate(rows):
        missing = [k for k in _KEYS if k not in row]
        if missing:
            raise ValueError(f"{path}: row {i} has no {', '.join(missing)} (write it with bench_robustness.py --json)")
    return rows


def load_cells(paths: Iterable[Path]) -> list[Cell]:
    """Every shield row of the JSON files (or of the *.json in directories) in `paths`, each paired with the
    `off` row of its cell. A row may be in several files (an `off` row is written again by every run of the same
    cell) if it is the same; two different rows under one name are an error, as is a shield row without its `off`
    row."""
    paths = [Path(p) for p in paths]
    files: list[Path] = []
    for path in paths:
        if path.is_dir():
            files += sorted(path.glob("*.json"))
        elif path.is_file():
            files.append(path)
        else:
            raise ValueError(f"{path}: no such file or directory")
    if not files:
        raise ValueError(f"no robustness JSON in {', '.join(map(str, paths))}")
    seen: dict[tuple[str, float, float, int, str], tuple[dict[str, Any], Path]] = {}
    for f in files:
        for row in _rows_of(f):
            key = (str(row["policy"]), float(row["radius"]), float(row["p"]), int(row["k"]), str(row["shield"]))
            counts = {k: row[k] for k in _KEYS}
            if key in seen and {k: seen[key][0][k] for k in _KEYS} != counts:
                raise ValueError(f"{key} differs between {seen[key][1]} and {f}: rename one of the shield settings")
            seen.setdefault(key, (row, f))
    cells = []
    for (policy, radius, p, k, shield), (row, f) in seen.items():
        if shield == OFF:
            continue
        off = seen.get((policy, radius, p, k, OFF))
        if off is None:
            where = f"{shield} on {policy}, r = {radius:g}, p = {p:g}, k = {k}"
            raise ValueError(f"{f}: {where} has no row with the shield off")
        cells.append(Cell(policy, radius, p, k, shield, row, off[0]))
    order = {"random": 0, "bc": 1}
    return sorted(cells, key=lambda c: (order.get(c.policy, 2), c.policy, c.radius, c.p, c.k, c.shield))


class Verdict(NamedTuple):
    """Each goal on one cell: True (met), False (not met) or None (no goal there)."""

    violating: bool | None
    success: bool | None
    changed: bool | None


def verdict(cell: Cell) -> Verdict:
    """The goals on one cell. Success is judged on the measured difference, its interval shown beside it."""
    if not cell.in_goal:
        return Verdict(None, None, None)
    trained = cell.kind == "trained"
    inside = violating_pct(cell.off) < VIOLATING_GOAL
    return Verdict(
        violating_pct(cell.on) < VIOLATING_GOAL,
        success_difference(cell)[0] >= SUCCESS_GOAL if trained else None,
        changed_pct(cell.on) <= CHANGED_GOAL if trained and inside else None,
    )


def _mark(ok: bool | None) -> str:
    return "" if ok is None else " (met)" if ok else " (**not met**)"


def table_rows(cells: Sequence[Cell]) -> list[list[str]]:
    rows = []
    for c in cells:
        v = verdict(c)
        d, lo, hi = success_difference(c)
        rows.append(
            [
                c.name,
                f"{c.radius:g}",
                c.setting,
                c.shield,
                f"{violating_pct(c.off):.2f} / **{violating_pct(c.on):.2f}**{_mark(v.violating)}",
                f"{success_pct(c.off):.1f} / {success_pct(c.on):.1f}",
                f"{d:+.1f} [{lo:+.1f}, {hi:+.1f}]{_mark(v.success)}",
                f"{changed_pct(c.on):.1f}{_mark(v.changed)}",
                f"{c.on['correction_sum'] / max(c.on['changed'], 1):.3f} / {c.on['correction_max']:.2f}",
                f"{c.on['episodes']}",
            ]
        )
    return rows


COLUMNS = [
    "policy",
    "r (m)",
    "plant",
    "shield",
    "violating % of constrained steps, off / on (goal < 0.5)",
    "success %, off / on",
    "success, on minus off (points) [95 %] (trained: goal ≥ −5)",
    "steps changed % (goal ≤ 10 where the policy is inside unshielded)",
    "correction mean / max",
    "episodes",
]


#: Each goal of `Verdict`: what the summary calls it, the cell's measure and its unit, and its sign (a miss is
#: worse the higher the measure times the sign).
_GOALS = (
    ("violating", "violating share under 0.5 % with the shield", lambda c: violating_pct(c.on), "{:.2f} %", 1),
    ("success", "trained policies' success at most 5 points under", lambda c: success_difference(c)[0], "{:+.1f}", -1),
    ("changed", "at most 10 % of steps changed on policies inside unshielded", lambda c: changed_pct(c.on), "{:.2f} %",
     1),
)  # fmt: skip


def summary(cells: Sequence[Cell]) -> str:
    """The goals over every cell, a line each (per shield setting when there are several): how many cells met
    them and the worst miss."""
    shields = list(dict.fromkeys(c.shield for c in cells))
    lines = []
    for shield in shields:
        mine = [c for c in cells if c.shield == shield]
        who = f"`{shield}`: " if len(shields) > 1 else ""
        for goal, text, measure, shown, sign in _GOALS:
            judged = [(c, ok) for c in mine if (ok := getattr(verdict(c), goal)) is not None]
            if not judged:
                continue
            missed = [c for c, ok in judged if not ok]
            line = f"- {who}{text}: met in {len(judged) - len(missed)} of {len(judged)} cells"
            if missed:
                w = max(missed, key=lambda c: sign * measure(c))
                line += f"; worst {shown.format(measure(w))} ({w.where})"
            lines.append(line)
        beyond = [c for c in mine if c.degradation]
        if beyond:
            w = max(beyond, key=lambda c: violating_pct(c.on))
            lines.append(
                f"- {who}beyond the goals (p > 0.2 or k > 1, no goal): at most {violating_pct(w.on):.2f} % violating "
                f"in {len(beyond)} cells ({w.name}, r = {w.radius:g}, p = {w.p:g}, k = {w.k})"
            )
    return "\n".join(lines)


NOTES = """\
`benchmarks/bench_robustness.py`: each cell is one policy at one radius on perturbed plants (p: every mass,
inertia, damping, armature and servo gain scaled by its own factor in [1 − p, 1 + p]; k: each command applied k
steps late, the shield told the delay), the shield on its nominal model. The shield off and on met the same
plants, resets and actions. Violating: constrained steps with Eq. 1's cost > 0, from the environment. Changed:
constrained steps whose action the shield changed; the correction is |executed − policy| of the decision actions
over those steps. The success interval is Newcombe's for two independent rates, so wider than a paired one would
be. Trained policies (mean action) are the reproduction's, trained without the shield at the radius of their row.
The goals are asked at p = 0.2, at one step of delay and at both; settings beyond them (p = 0.3, two steps of delay)
are marked "degradation", the milder ones "no goal"."""
