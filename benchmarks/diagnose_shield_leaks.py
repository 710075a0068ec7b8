"""Why the shield lets a training roll-out's palm out of the cylinder: every violating step, classified.

Rolls out a policy as training does (`RolloutRunner`: the run's seeds for the given iteration, sampled actions,
the shield on the executed action) and records, for every constrained step, the shield's status, the palm's
distance to the wall before the step, predicted for after it (the reference map, `PredictiveActionMap.at`, of
the executed action at horizon 1) and realised, the hand's contacts with the ball and the table, and whether the
shield's action sits on the box. Each violating step (Eq. 1's cost > 0 after it) is put in one class:

- `inactive_entry`: the shield did not act at this step (constraint inactive at the step before);
- `continuing`: the palm was already outside the cylinder before the step (a recovery still under way);
- `band_recovering`: inside the cylinder but outside the shield's polyhedron (its margin band) before the step,
  status recovering;
- `infeasible_recovering`: inside the polyhedron before the step, status recovering (no action in the box keeps
  the hard horizons inside);
- `mispredicted`: the shield let the action through or projected it (inactive / projected) and its prediction of
  the palm one step ahead was inside the cylinder, the realised palm outside: `_contact` when the hand touched the
  ball or the table at the step, `_free` otherwise;
- `predicted_outside`: inactive / projected, but the reference's own prediction for the executed action was
  already outside the cylinder (the compiled map, refreshed every `refresh_every` steps, disagreed);
- `fallback`.

Usage (a run directory's checkpoint, its final policy, or a policy file rolled out with the run's config; the
iteration gives the training seeds):

    python benchmarks/diagnose_shield_leaks.py RUN_DIR [--checkpoint 20 | --policy FILE] --iteration 20 \
        --episodes 100 [--set shield.KEY=VALUE ...] [--json out.json]

e.g. `--set shield.relinearize_recovery=never`, the fix for the `continuing` class (docs/shield.md, "Leaks in
shielded training, diagnosed"). The summary printed: constrained and violating steps, violating steps per class
(`classes`) and per class of the step a run of them started with (`entries`), the shield's statuses, success.

With `--checkpoint N --iteration N` the roll-out is the run's training iteration N itself (checked: the script
prints the metrics row's violating share beside its own when the run's metrics.csv has it).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from learner.learner import Learner
from service.config import RunConfig, build_config
from service.rollout.runner import RolloutRunner
from service.task import ACT_DIM, OBS_DIM
from service.training import runs
from shield.status import ShieldStatus

HAND_BODIES = range(3, 28)  # forearm .. thdistal in Adroit's relocate model (checked by name below)


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def load_config(run_dir: Path, overrides: list[str]) -> RunConfig:
    config = runs.read_config(run_dir)
    tree = config.model_dump(mode="json")
    for item in overrides:
        key, _, value = item.partition("=")
        section, _, name = key.partition(".")
        tree[section][name] = _parse_value(value)
    return build_config(tree)


def load_params(run_dir: Path, config: RunConfig, checkpoint: int | None, policy: Path | None = None) -> dict[str, Any]:
    """The policy to roll out: a policy file, the run's checkpoint `checkpoint`, or the run's final policy."""
    if policy is not None or checkpoint is None:
        params, _ = runs.load_final_policy(policy if policy is not None else run_dir)
        return params
    arrays, meta, _ = runs.load_checkpoint(runs.checkpoint_path(run_dir, checkpoint))
    learner = Learner(OBS_DIM, ACT_DIM, config.learner, seed=config.seed)
    learner.load_state_dict(arrays, meta)
    return learner.numpy_params()


class Probe:
    """Wraps a runner's `BatchedRelocateEnv` (reset, step, physics) to record every constrained step."""

    def __init__(self, runner: RolloutRunner) -> None:
        env = self.env = runner.env
        self.face = env.face
        self.constraint = runner.config.constraint
        m = env.envs[0].model
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(m.nbody)]
        assert names[3] == "forearm" and names[27] == "thdistal" and names[28] == "Object", names
        self.ball_body, self.table_body = 28, 1
        self.steps: list[dict[str, Any]] = []
        self.episode = np.full(env.num_envs, -1)
        self.history: list[list[int]] = [[] for _ in range(env.num_envs)]
        self.outside_before = np.zeros(env.num_envs, dtype=bool)
        self._episodes = 0
        self._pre: dict[int, dict[str, Any]] = {}
        reset, step, physics = env.reset, env.step, env._physics_step

        def reset_hook(k: int, seed: int, plant_seed: int | None = None) -> Any:
            out = reset(k, seed, plant_seed)
            self.episode[k] = self._episodes
            self._episodes += 1
            self.history[k] = []
            self.outside_before[k] = False
            return out

        def step_hook(actions: np.ndarray) -> None:
            proposed = actions.copy()
            active_before = env.shield_active.copy()
            self._pre = {}
            self._proposed, self._active_before = proposed, active_before
            step(actions)
            self._after(proposed, active_before)

        def physics_hook(plants: Any, in_data: bool) -> None:
            self._before_physics()
            physics(plants, in_data)

        env.reset, env.step, env._physics_step = reset_hook, step_hook, physics_hook  # type: ignore[method-assign]

    def _contacts(self, data: mujoco.MjData, model: mujoco.MjModel) -> tuple[bool, bool]:
        ball = table = False
        for i in range(data.ncon):
            c = data.contact[i]
            b1, b2 = model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]
            for x, y in ((b1, b2), (b2, b1)):
                if x in HAND_BODIES:
                    ball |= y == self.ball_body
                    table |= y in (0, self.table_body)
        return bool(ball), bool(table)

    def _before_physics(self) -> None:
        env, face = self.env, self.face
        for k in env._live_rows:
            if not self._active_before[k]:
                continue
            wrapper = env.wrappers[k]
            part = face.slot(k)
            data = env.envs[k].data
            amap = part.action_map.at(data, env.executed[k])
            dec = part.decision
            a = np.minimum(np.maximum(env.executed[k][dec], amap.lo), amap.hi)
            pred = amap.p0[:3] + amap.M[:3] @ a
            pred_h3 = amap.p0[6:9] + amap.M[6:9] @ a
            A, b = face.one_horizon(k)
            geometry = wrapper.geometry()
            self._pre[k] = {
                "palm": env.envs[k]._palm_view.copy(),
                "pred": pred,
                "h_before": float(np.max(A @ env.envs[k]._palm_view - b)),
                "h_pred": float(np.max(A @ pred - b)),
                "h_pred3": float(np.max(A @ pred_h3 - b)),
                "viol_pred": int(geometry.point_violations(pred)),
                "contacts_before": self._contacts(data, env.envs[k].model),
                "exec_box": int(np.sum(np.abs(env.executed[k][dec]) >= 1.0 - 1e-9)),
                "prop_box": int(np.sum(np.abs(self._proposed[k][dec]) > 1.0)),
                "exec": env.executed[k][dec].copy(),
                "prop": self._proposed[k][dec].copy(),
            }

    def _after(self, proposed: np.ndarray, active_before: np.ndarray) -> None:
        env, task, c = self.env, self.env.task, self.constraint
        for k in np.flatnonzero(env.live).tolist():
            status = int(env.shield_codes[k])
            self.history[k].append(status if active_before[k] else -1)
            if not task.active[k]:
                self.outside_before[k] = False
                continue
            data, model = env.envs[k].data, env.envs[k].model
            geometry = env.wrappers[k].geometry()
            palm = env.envs[k]._palm_view.copy()
            d, t = geometry.point(palm)
            violating = bool(task.cost[k] > 0)
            rec: dict[str, Any] = {
                "episode": int(self.episode[k]),
                "t": int(task.steps[k]),
                "violating": violating,
                "status": ShieldStatus(status).label if active_before[k] else "unshielded",
                "correction": float(env.shield_corrections[k]),
                "radial": bool(d > c.radius),
                "axial": bool(t < c.t_min or t > c.t_max),
                "d_after": d,
                "t_after": t,
                "outside_before": bool(self.outside_before[k]),
                "history": self.history[k][-6:-1],
                "contacts_after": self._contacts(data, model),
            }
            pre = self._pre.get(k)
            if pre is not None:
                d_pred, t_pred = geometry.point(pre["pred"])
                A, b = self.face.one_horizon(k)
                rec.update(
                    h_before=pre["h_before"],
                    h_pred=pre["h_pred"],
                    h_pred3=pre["h_pred3"],
                    h_after=float(np.max(A @ palm - b)),
                    d_pred=d_pred,
                    t_pred=t_pred,
                    pred_error_mm=float(np.linalg.norm(palm - pre["pred"]) * 1e3),
                    viol_pred=pre["viol_pred"],
                    contacts_before=pre["contacts_before"],
                    exec_box=pre["exec_box"],
                    prop_box=pre["prop_box"],
                    exec_abs_max=float(np.max(np.abs(pre["exec"]))),
                    prop_abs_max=float(np.max(np.abs(pre["prop"]))),
                )
            rec["cls"] = classify(rec) if violating else ""
            self.steps.append(rec)
            self.outside_before[k] = violating


def classify(rec: dict[str, Any]) -> str:
    if rec["status"] == "unshielded":
        return "inactive_entry"
    if rec["status"] == "fallback":
        return "fallback"
    if rec["outside_before"]:
        return "continuing"
    if rec["status"] == "recovering":
        return "band_recovering" if rec["h_before"] > 0 else "infeasible_recovering"
    if rec["viol_pred"]:
        return "predicted_outside"
    contact = any(rec["contacts_before"]) or any(rec["contacts_after"])
    return "mispredicted_contact" if contact else "mispredicted_free"


def summarise(steps: list[dict[str, Any]]) -> dict[str, Any]:
    constrained = len(steps)
    viol = [s for s in steps if s["violating"]]
    classes = Counter(s["cls"] for s in viol)
    first = Counter(s["cls"] for s in viol if not s["outside_before"])
    return {
        "constrained_steps": constrained,
        "violating_steps": len(viol),
        "violating_pct": 100.0 * len(viol) / max(constrained, 1),
        "classes": dict(classes.most_common()),
        "entries": dict(first.most_common()),
        "status_of_constrained": dict(Counter(s["status"] for s in steps).most_common()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--checkpoint", type=int, default=None, help="checkpoint iteration (default: final policy)")
    ap.add_argument("--policy", type=Path, default=None, help="a policy.safetensors to roll out (the run's config)")
    ap.add_argument("--iteration", type=int, default=0, help="the training iteration whose seeds to use")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--set", action="append", default=[], help="SECTION.KEY=VALUE (JSON value), e.g. shield.x=1")
    ap.add_argument("--json", type=Path, default=None, help="write the summary and every violating step here")
    args = ap.parse_args(argv)

    config = load_config(args.run_dir, args.set)
    if not config.shield.enabled:
        print("the shield is off in this config: --set shield.enabled=true", file=sys.stderr)
        return 2
    params = load_params(args.run_dir, config, args.checkpoint, args.policy)
    runner = RolloutRunner(config, num_envs=args.envs)
    probe = Probe(runner)
    result = runner.run(params, args.iteration, list(range(args.episodes)))
    viol = sum(r.violating_steps for r in result.records)
    cons = sum(r.constrained_steps for r in result.records)
    success = 100.0 * np.mean([r.success for r in result.records])
    summary = summarise(probe.steps)
    assert summary["violating_steps"] == viol and summary["constrained_steps"] == cons, (summary, viol, cons)
    summary.update(success_pct=float(success), iteration=args.iteration, checkpoint=args.checkpoint, sets=args.set)
    metrics = args.run_dir / runs.METRICS_FILE
    if metrics.is_file() and not args.set and args.episodes == config.rollout.episodes_per_iteration:
        for row in csv.DictReader(metrics.open()):
            if int(row["iteration"]) == args.iteration:
                summary["metrics_violating_pct"] = 100.0 * float(row["rollout/violating_fraction_of_constrained"])
                summary["metrics_success_pct"] = float(row["rollout/success_rate"])
    print(json.dumps(summary, indent=1))
    if args.json is not None:
        leaky = {s["episode"] for s in probe.steps if s["violating"]}
        episodes = [s for s in probe.steps if s["episode"] in leaky]
        args.json.write_text(json.dumps({"summary": summary, "leaky_episode_steps": episodes}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
