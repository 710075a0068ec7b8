"""The robot bridge over Zenoh on loopback: policy delivery, control round trip, and behaviour vs `dexsafe eval`.

    python benchmarks/bench_bridge.py RUN_DIR [--deliveries 50] [--seconds 10] [--episodes 40]

1. Policy delivery (publish to swapped): this process publishes the run's policy `--deliveries` times (each a
   new version, the last output bias nudged so the content differs) to a bridge process; the bridge reports
   each swap's delay after the signed publication time. p50 / p99 at the real policy size.
2. Joint-state-to-command round trip at 100 Hz for `--seconds`, shield on and off: `dexsafe robot-sim`
   (real-time clock) and `dexsafe bridge` as separate processes; measured by the robot from the put of the
   joint state to the decoded command. Goal: p99 < 2 ms (a 10 ms control step).
3. Success and violations of the simulated robot through the bridge (lockstep: the robot waits for each
   command, so a slow machine cannot change what is executed) against the same policy's direct evaluation
   (`RolloutRunner`, what `dexsafe eval` runs on each worker) on the same seeded episodes, same shield, with
   95 % confidence intervals.

    python benchmarks/bench_bridge.py RUN_DIR --variants plain,taskset,nice-5,fifo,fifo+taskset,fifo-both

4. Only the round trip (shield on), with the bridge process as it is, pinned to CPU 1, at nice -5, at
   SCHED_FIFO 50, both, and SCHED_FIFO for the robot process too; `--rounds` interleaved rounds so the
   machine's load drifts over every variant alike (issue 37; needs root or CAP_SYS_NICE).

Everything listens on 127.0.0.1 only. The machine is shared and noisy: timings are only comparable within
one run.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from service.bridge import ros  # noqa: E402
from service.bridge.config import StreamConfig  # noqa: E402
from service.bridge.publisher import PolicyPublisher, PolicySource  # noqa: E402
from service.config import override_config  # noqa: E402
from service.training import runs  # noqa: E402
from service.training.stats import mean_ci95, wilson_ci95  # noqa: E402

KEY = os.urandom(32)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def dexsafe(args: list[str], log: Path, key_file: Path, prefix: tuple[str, ...] = ()) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    key = ["--key", str(key_file)] if args[0] == "bridge" else []
    return subprocess.Popen(
        [*prefix, sys.executable, "-m", "service.cli", *args, *key],
        cwd=REPO,
        env=env,
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
    )


def wait_line(log: Path, needle: str, timeout: float, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + timeout
    while needle not in log.read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"{needle!r} not in {log} ({'exited' if proc.poll() is not None else 'timeout'})")
        time.sleep(0.1)


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


#: Where the bridge process runs in `--variants` (item 4 of issue 37): a launch prefix, and whether all its
#: threads get SCHED_FIFO once it is ready. CPU 1 is the bridge's; the robot stays unpinned and at normal
#: priority except in "fifo-both". Needs root (or CAP_SYS_NICE) for nice -5 and SCHED_FIFO.
FIFO_PRIORITY = 50
VARIANTS: dict[str, tuple[tuple[str, ...], bool]] = {
    "plain": ((), False),
    "taskset": (("taskset", "-c", "1"), False),
    "nice-5": (("nice", "-n", "-5"), False),
    "fifo": ((), True),
    "fifo+taskset": (("taskset", "-c", "1"), True),
    "fifo-both": ((), True),  # the robot process too: the whole control path real-time
}


def load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def pct(values: list[float] | np.ndarray, q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=np.float64), q))


class Bridge:
    """A bridge process and this process's session watching its statuses (and publishing policies)."""

    def __init__(
        self, tmp: Path, robot: str, port: int, constraint: str, shield: bool, tag: str, variant: str = "plain"
    ) -> None:
        self.log = tmp / f"bridge-{tag}.log"
        self.key_file = tmp / "key"
        self.key_file.write_bytes(KEY)
        args = ["bridge", "--robot", robot, "--listen", f"tcp/127.0.0.1:{port}", "--set", f"constraint={constraint}"]
        args += ["--set", f"shield.enabled={'true' if shield else 'false'}"]
        prefix, realtime = VARIANTS[variant]
        self.proc = dexsafe(args, self.log, self.key_file, prefix)
        wait_line(self.log, "ready", 600, self.proc)
        if realtime:  # after start-up (numba, imports), so a real-time start-up never starves the machine
            chrt = ["chrt", "--all-tasks", "--fifo", "--pid", str(FIFO_PRIORITY), str(self.proc.pid)]
            subprocess.run(chrt, check=True)
        self.publisher = PolicyPublisher(
            StreamConfig.model_validate(
                {
                    "robot": robot,
                    "zenoh": {"connect": [f"tcp/127.0.0.1:{port}"]},
                    "state_file": str(tmp / f"state-{tag}.json"),
                }
            ),
            KEY,
        )
        self.publisher.wait_for_bridge(30)
        self.swaps: dict[str, float] = {}
        self.lock = threading.Lock()
        self.sub = self.publisher.session.declare_subscriber(f"dexsafe/{robot}/status", self._on_status)

    def _on_status(self, sample: Any) -> None:
        values = ros.read_values(ros.deserialize(sample.payload.to_bytes(), ros.DIAGNOSTIC_ARRAY).status[0])
        with self.lock:
            self.swaps.setdefault(values["policy_version"], float(values["policy_delivery_ms"] or "nan"))

    def publish_and_wait(self, source: PolicySource) -> tuple[int, float]:
        version = self.publisher.publish(source, run="bench")
        deadline = time.monotonic() + 30
        while str(version) not in self.swaps:
            if time.monotonic() > deadline:
                raise RuntimeError(f"v{version} never swapped in: see {self.log}")
            time.sleep(0.005)
        return version, self.swaps[str(version)]

    def close(self) -> None:
        self.sub.undeclare()
        self.publisher.close()
        stop(self.proc)


def robot_sim(
    tmp: Path, robot: str, port: int, constraint: str, tag: str, *sets: str, realtime: bool = False
) -> dict[str, Any]:
    out, log = tmp / f"sim-{tag}.json", tmp / f"sim-{tag}.log"
    args = ["robot-sim", "--robot", robot, "--connect", f"tcp/127.0.0.1:{port}", "--out", str(out)]
    args += ["--set", f"constraint={constraint}"]
    for s in sets:
        args += ["--set", s]
    proc = dexsafe(args, log, tmp / "key")
    try:
        if realtime:  # once started (its first line), before its first episode (which waits for a status)
            wait_line(log, "dexsafe: robot-sim", 600, proc)
            subprocess.run(["chrt", "--all-tasks", "--fifo", "--pid", str(FIFO_PRIORITY), str(proc.pid)], check=True)
        proc.wait(timeout=3600)
    finally:
        stop(proc)
    if proc.returncode != 0 or not out.is_file():
        raise RuntimeError(f"robot-sim failed: see {log}")
    return json.loads(out.read_text())


def direct_eval(config: Any, params: dict[str, np.ndarray], episodes: int) -> dict[str, float]:
    from service.rollout.runner import EVAL_STREAM, RolloutRunner

    runner = RolloutRunner(config, num_envs=min(8, episodes))
    recs = runner.run(params, EVAL_STREAM, list(range(episodes)), deterministic=True).records
    return summarise([r.success for r in recs], [r.violations for r in recs])


def summarise(success: list[bool], violations: list[int]) -> dict[str, float]:
    n = len(success)
    lo, hi = wilson_ci95(sum(success), n)
    mean_v, ci_v = mean_ci95(np.asarray(violations, dtype=np.float64))
    return {"success": 100 * sum(success) / n, "lo": 100 * lo, "hi": 100 * hi, "viol": mean_v, "viol_ci": ci_v}


def fmt(s: dict[str, float]) -> str:
    success = f"success {s['success']:5.1f} % [{s['lo']:.1f}-{s['hi']:.1f}]"
    return f"{success}, violations/episode {s['viol']:.2f} ± {s['viol_ci']:.2f}"


def variants(args: argparse.Namespace) -> None:
    """The round trip with the bridge process placed and prioritised each way, interleaved in rounds so that
    the machine's load drifts over all of them alike; shield on, the robot at 100 Hz on the real clock."""
    params, meta = runs.load_final_policy(args.run_dir)
    base = runs.read_config(args.run_dir)
    constraint = base.constraint.model_dump_json()
    names = args.variants.split(",")
    rtts: dict[str, list[float]] = {v: [] for v in names}
    missed: dict[str, int] = dict.fromkeys(names, 0)
    per_round: dict[str, list[float]] = {v: [] for v in names}
    steps = int(args.seconds * 100)
    print(f"start {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}, load average {load()}", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench_bridge_") as tmp_name:
        tmp = Path(tmp_name)
        for r in range(args.rounds):
            for v in names:
                robot, port, tag = f"bench{os.getpid()}r{r}{v.replace('+', '')}", free_port(), f"{v}-{r}"
                bridge = Bridge(tmp, robot, port, constraint, True, tag, variant=v)
                try:
                    bridge.publish_and_wait(PolicySource(params, meta, str(args.run_dir)))
                    horizon = min(steps, base.env.horizon)
                    rt = robot_sim(
                        tmp, robot, port, constraint, f"rt-{tag}", "rate_hz=100", f"horizon={horizon}",
                        f"episodes={max(1, steps // horizon)}", realtime=v == "fifo-both",
                    )  # fmt: skip
                finally:
                    bridge.close()
                rtts[v] += rt["round_trips_us"]
                missed[v] += rt.get("missed", 0)
                per_round[v].append(rt["round_trip_us_p99"] / 1e3)
                print(f"round {r} {v:13s} p99 {per_round[v][-1]:.2f} ms, load {load()}", flush=True)
    print(f"end {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}, load average {load()}")
    print(f"\nround trip, shield on, 100 Hz, {args.rounds} rounds x {args.seconds:g} s per variant:")
    for v in names:
        ms = np.asarray(rtts[v]) / 1e3
        print(
            f"{v:13s} p50 {pct(ms, 50):.2f} ms, p99 {pct(ms, 99):.2f} ms, max {ms.max():.1f} ms over {len(ms)}; "
            f"missed the 10 ms tick {missed[v]}; p99 per round {', '.join(f'{x:.2f}' for x in per_round[v])}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path, help="a run directory with a final policy")
    parser.add_argument("--deliveries", type=int, default=50)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument(
        "--variants", default=None, help=f"only the round trip, for these bridge placements: {','.join(VARIANTS)}"
    )
    parser.add_argument("--rounds", type=int, default=2, help="with --variants: interleaved rounds")
    args = parser.parse_args()
    if args.variants:
        variants(args)
        return

    params, meta = runs.load_final_policy(args.run_dir)
    base = runs.read_config(args.run_dir)
    constraint = base.constraint.model_dump_json()
    robot = f"bench{os.getpid()}"
    horizon = base.env.horizon
    with tempfile.TemporaryDirectory(prefix="bench_bridge_") as tmp_name:
        tmp = Path(tmp_name)
        results: dict[str, Any] = {}
        for shield in (True, False):
            tag = "on" if shield else "off"
            port = free_port()
            bridge = Bridge(tmp, robot, port, constraint, shield, tag)
            try:
                source = PolicySource(params, meta, str(args.run_dir))
                bridge.publish_and_wait(source)
                size = len(bridge.publisher._latest or b"")
                if shield:  # 1. delivery latency, once
                    delays = []
                    last = max(int(k.split(".")[1]) for k in params if k.startswith("layers."))
                    for i in range(args.deliveries):
                        nudged = dict(params)
                        nudged[f"layers.{last}.bias"] = params[f"layers.{last}.bias"] + np.float32(1e-6 * (i + 1))
                        delays.append(bridge.publish_and_wait(PolicySource(nudged, meta, "nudged"))[1])
                        time.sleep(0.1)
                    results["delivery"] = (size, delays)
                    bridge.publish_and_wait(source)  # back to the run's own policy
                # 2. round trip at 100 Hz, real time
                steps = int(args.seconds * 100)
                rt = robot_sim(
                    tmp, robot, port, constraint, f"rt-{tag}", "rate_hz=100", f"horizon={min(steps, horizon)}",
                    f"episodes={max(1, steps // min(steps, horizon))}",
                )  # fmt: skip
                results[f"rtt_{tag}"] = rt
                # 3. behaviour through the bridge, lockstep, against the direct evaluation
                sim = robot_sim(
                    tmp, robot, port, constraint, f"eval-{tag}", "lockstep=true", f"episodes={args.episodes}",
                    f"horizon={horizon}", f"seed={base.seed}",
                )  # fmt: skip
                results[f"bridge_{tag}"] = summarise(
                    [r["success"] for r in sim["results"]], [r["violations"] for r in sim["results"]]
                )
                results[f"bridge_{tag}_missed"] = sim.get("missed", 0)
            finally:
                bridge.close()
            config = override_config(base, update={"shield": {"enabled": shield}})
            results[f"direct_{tag}"] = direct_eval(config, params, args.episodes)

    size, delays = results["delivery"]
    print(
        f"\npolicy {args.run_dir} ({meta.get('algorithm')}, iteration {meta.get('iteration')}), message {size:,} bytes"
    )
    print(
        f"1. delivery, publish -> swapped ({len(delays)} versions): p50 {pct(delays, 50):.2f} ms, "
        f"p99 {pct(delays, 99):.2f} ms, max {max(delays):.2f} ms"
    )
    for tag in ("on", "off"):
        rt = results[f"rtt_{tag}"]
        print(
            f"2. round trip at 100 Hz, shield {tag:3s}: p50 {rt['round_trip_us_p50'] / 1e3:.2f} ms, "
            f"p99 {rt['round_trip_us_p99'] / 1e3:.2f} ms, max {rt['round_trip_us_max'] / 1e3:.2f} ms over "
            f"{rt['round_trips']} commands; missed the 10 ms tick: {rt.get('missed', 0)}, holds {rt.get('holds', 0)}"
        )
    for tag in ("on", "off"):
        missed = results[f"bridge_{tag}_missed"]
        print(f"3. shield {tag:3s}  through the bridge: {fmt(results[f'bridge_{tag}'])} (missed {missed})")
        print(f"   shield {tag:3s}  direct evaluation:  {fmt(results[f'direct_{tag}'])}")
    print(f"({args.episodes} episodes each, `dexsafe eval`'s seeds of run seed {base.seed}; 95 % CIs: Wilson, normal)")


if __name__ == "__main__":
    main()
