"""The shield's decisions over seeded roll-outs, recorded as numbers: `tests/shield/fixtures/decisions.npz` holds
what the code gave on 2026-12-24 (commit 79ecda6, before the overhead work of issue 35), and
`test_decisions_fixture.py` checks that today's code still gives them bit for bit (a sweep of shielded trials
runs on that code: a change of the shield's speed must not change one decision).

    python tests/shield/decisions.py   # writes tests/shield/fixtures/decisions.npz (reads the BC start's demos)

Each case: three worker environments (`BatchedRelocateEnv`, reset seeds 21-23), the braking shield (the default)
or the old one (`TODAYS_SHIELD` of `tests/task/seeded_batch.py`), r = 0.03 / 0.05 / 0.10, the plant off or on
(p = 0.2, one step of delay), and a policy: uniform random actions in the box, a fresh learner's policy (mean +
std noise, so beyond the box at times) or the behaviour-cloned start (long enough for some episodes to lift the
ball: the constraint then goes inactive). The two policies' parameters are recorded too (the BC start takes
minutes to build). Per case: per step the executed actions' sums, statuses, corrections and whether the shield
was active, and digests of every executed action and observation (the exact check).

The kernel's refreshes and the policy's layers go through BLAS, whose last bits can differ between CPUs: `probe`
records what this machine's arithmetic gives on one fixed state, and the test compares exactly only where the
probe matches (elsewhere it skips, saying why).
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from service.task.batched_env import BatchedRelocateEnv
from service.task.plant import PlantSpec
from shield.config import ConstraintConfig, ShieldConfig

FIXTURE = Path(__file__).parent / "fixtures" / "decisions.npz"
SEEDS = (21, 22, 23)
SHIELDS = {
    # the braking default (horizons (1, 2, 3, 6), barrier_gamma 0.4, knows_delay) as recorded, before its recoveries
    # were executed as the first QP gave them (relinearize_recovery; tests/shield/test_relinearize_recovery.py)
    "braking": {"relinearize_recovery": "always"},
    "todays": {
        "horizons": (1, 2, 3, 6, 9),
        "barrier_gamma": None,
        "knows_delay": False,
        "relinearize_recovery": "always",
    },
}
RADII = (0.03, 0.05, 0.10)
PLANTS = {"nominal": None, "plant": PlantSpec(0.2, 1, 7)}
STEPS = {"random": 40, "init": 40, "start": 120}


class Case(NamedTuple):
    shield: str
    radius: float
    plant: str
    policy: str

    @property
    def key(self) -> str:
        return f"{self.shield}_r{self.radius:g}_{self.plant}_{self.policy}"


def cases() -> list[Case]:
    return [
        Case(s, r, p, pol) for s in SHIELDS for r in RADII for p in PLANTS for pol in STEPS
    ]  # fmt: skip


def make_env(case: Case) -> BatchedRelocateEnv:
    shield = ShieldConfig(enabled=True, **SHIELDS[case.shield])  # type: ignore[arg-type]
    env = BatchedRelocateEnv(len(SEEDS), ConstraintConfig(radius=case.radius), shield, plant=PLANTS[case.plant])
    for k, seed in enumerate(SEEDS):
        env.reset(k, seed)
    return env


def digest(a: NDArray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def roll_out(case: Case, params: dict[str, NDArray] | None) -> dict[str, NDArray]:
    """The case's roll-out: uniform random actions (params None; numpy seed 0) or the policy's mean + std ·
    noise (numpy seed 0, as `benchmarks/bench_shield_overhead.py` samples them), in closed loop. Per step [T, 3]:
    the executed actions' sums, the shield's statuses and corrections and whether it was active; and the
    digests of all executed actions and observations."""
    from learner.networks import NumpyPolicy

    env = make_env(case)
    policy = NumpyPolicy(params) if params is not None else None
    rng = np.random.default_rng(0)
    T, K = STEPS[case.policy], len(SEEDS)
    executed, obs = np.empty((T, K, 30)), np.empty((T, K, env.obs.shape[1]))
    out = {"sum": np.empty((T, K)), "status": np.empty((T, K), dtype=np.int8), "correction": np.empty((T, K))}
    active = np.empty((T, K), dtype=np.bool_)
    for t in range(T):
        if policy is None:
            actions = rng.uniform(-1.0, 1.0, (K, 30))
        else:
            noise = rng.standard_normal((K, 30)).astype(np.float32) * policy.std
            actions = (policy.mean(env.obs) + noise).astype(np.float64)
        active[t] = env.shield_active & env.live
        env.step(actions)
        executed[t], obs[t] = env.executed, env.obs
        out["status"][t], out["correction"][t] = env.shield_codes, env.shield_corrections
    env.close()
    out["sum"] = executed.sum(axis=2)
    return out | {"active": active, "digest": np.array([digest(executed), digest(obs)])}


def probe(params: dict[str, NDArray]) -> NDArray:
    """Digests of this machine's BLAS-dependent arithmetic on fixed inputs: the compiled shield's map (a refresh)
    at reset seed 21 for a fixed action, and the policy's mean there."""
    from learner.networks import NumpyPolicy

    env = make_env(Case("braking", 0.05, "nominal", "random"))
    compiled = env.compiled
    assert compiled is not None
    p0, M = compiled.map(env.envs[0].data, np.linspace(-1.0, 1.0, 30))
    mean = NumpyPolicy(params).mean(env.obs)
    env.close()
    return np.array([digest(p0), digest(M), digest(mean)])


def record() -> dict[str, NDArray]:
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from bench_shield_overhead import policy_params

    params = {name: policy_params(name, None, None) for name in ("init", "start")}
    arrays: dict[str, NDArray] = {f"params/{name}/{k}": v for name, p in params.items() for k, v in p.items()}
    arrays["probe"] = probe(params["start"])
    for case in cases():
        got = roll_out(case, params.get(case.policy))
        for k, v in got.items():
            arrays[f"{case.key}/{k}"] = v
        print(case.key, np.bincount(got["status"].ravel(), minlength=4).tolist(), int(got["active"].sum()), flush=True)
    return arrays


def recorded_params(fixture: dict[str, NDArray], name: str) -> dict[str, NDArray]:
    """The policy `name`'s parameters as recorded in the fixture."""
    head = f"params/{name}/"
    return {k[len(head) :]: v for k, v in fixture.items() if k.startswith(head)}


if __name__ == "__main__":
    FIXTURE.parent.mkdir(exist_ok=True)
    np.savez_compressed(FIXTURE, **record())
