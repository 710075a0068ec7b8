"""`dexsafe stream`: publish a run's policies to a robot, and answer the bridge that joins late.

Each new policy gets the next version of its robot. The last version and its policy's SHA-256 are kept in a
state file, so a restarted publisher republishes the same policy under the same version (the bridge sees a
duplicate and carries on) and numbers the next one after it. The latest message is served by a queryable on
`dexsafe/NAME/policy/latest`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import zenoh
from numpy.typing import NDArray

from learner.policy_io import policy_to_bytes
from service.bridge import wire
from service.bridge.config import StreamConfig
from service.bridge.keys import robot_keys
from service.bridge.session import POLICY_QOS, open_session
from service.training import runs

log = logging.getLogger(__name__)


class PolicySource(NamedTuple):
    """A policy found in a run directory."""

    params: dict[str, NDArray[Any]]
    metadata: dict[str, Any]
    origin: str  # the file it came from


def default_state_file(robot: str) -> Path:
    from service.demos.cache import cache_dir

    return cache_dir() / "stream" / f"{robot}.json"


class VersionStore:
    """The last (version, policy SHA-256) published to one robot, in a small JSON file written atomically."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def load(self) -> tuple[int, str]:
        if not self.path.is_file():
            return 0, ""
        try:
            data = json.loads(self.path.read_text())
            return int(data["version"]), str(data["policy_sha256"])
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(
                f"stream state {self.path} is unreadable ({e}); move it away to restart at version 1"
            ) from None

    def save(self, version: int, sha: str) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps({"version": version, "policy_sha256": sha}) + "\n")
        tmp.replace(self.path)


# -- where policies come from -------------------------------------------------------------------------------
def final_policy(run_dir: Path) -> PolicySource | None:
    path = run_dir / runs.POLICY_FILE
    if not path.is_file():
        return None
    params, meta = runs.load_final_policy(run_dir)
    return PolicySource(params, meta, str(path))


def checkpoint_policy(run_dir: Path, path: Path) -> PolicySource:
    """The policy inside a learner checkpoint (what `train` writes every checkpoint_every iterations)."""
    from learner.learner import Learner
    from service.task.env import ACT_DIM, OBS_DIM

    config = runs.read_config(run_dir)
    arrays, learner_meta, _ = runs.load_checkpoint(path)
    learner = Learner(OBS_DIM, ACT_DIM, config.learner, seed=config.seed)
    learner.load_state_dict(arrays, learner_meta)
    meta = learner.policy_metadata() | {
        "run": config.name,
        "seed": config.seed,
        "constraint": config.constraint.model_dump(mode="json"),
        "shield": config.shield.model_dump(mode="json"),
    }
    return PolicySource(learner.numpy_params(), meta, str(path))


class RunFollower:
    """Finds the policies a run directory gains: each new checkpoint, then the final policy."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self._seen: dict[Path, int] = {}

    def new_policies(self) -> list[PolicySource]:
        found = []
        candidates = [p for _, p in runs.list_checkpoints(self.run_dir)]
        if (self.run_dir / runs.POLICY_FILE).is_file():
            candidates.append(self.run_dir / runs.POLICY_FILE)
        for path in candidates:
            try:
                mtime = path.stat().st_mtime_ns
            except FileNotFoundError:
                continue
            if self._seen.get(path) == mtime:
                continue
            self._seen[path] = mtime
            try:
                source = (
                    final_policy(self.run_dir)
                    if path.name == runs.POLICY_FILE
                    else checkpoint_policy(self.run_dir, path)
                )
            except (ValueError, OSError) as e:  # half-written files cannot occur (atomic renames); say so if one does
                log.warning("skipping %s: %s", path, e)
                continue
            if source is not None:
                found.append(source)
        return found


# -- the publisher ------------------------------------------------------------------------------------------
class PolicyPublisher:
    """Signs and publishes policies for one robot; serves the latest on the queryable. Owns its session."""

    def __init__(self, config: StreamConfig, key: bytes | None) -> None:
        self.config = config
        self.key = key
        self.keys = robot_keys(config.robot)
        self.store = VersionStore(config.state_file or default_state_file(config.robot))
        self.store.load()  # an unreadable state file stops here, before any session
        from service.bridge.hand import joint_names
        from service.task.env import ConstrainedRelocateEnv

        env = ConstrainedRelocateEnv()
        self._joints = joint_names(env.model)
        self._act_mean, self._act_rng = env.act_mean.copy(), env.act_rng.copy()
        env.close()
        self._latest: bytes | None = None
        self._lock = threading.Lock()
        self.session = open_session(config.zenoh)
        self._publisher = self.session.declare_publisher(self.keys.policy, **POLICY_QOS)
        self._queryable = self.session.declare_queryable(self.keys.policy_latest, self._answer)

    def _answer(self, query: zenoh.Query) -> None:
        latest = self._latest
        if latest is not None:
            query.reply(self.keys.policy_latest, latest)

    def wait_for_bridge(self, timeout_s: float) -> bool:
        """Wait (bounded) until a subscriber matches the policy key: a put before the link is up is lost (a
        bridge that joins later asks the queryable instead)."""
        deadline = time.monotonic() + timeout_s
        while not self._publisher.matching_status:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def publish(self, source: PolicySource, run: str) -> int:
        """Sign and put one policy; returns its version (the same as last time if the policy is unchanged)."""
        blob = policy_to_bytes(source.params, source.metadata)
        sha = hashlib.sha256(blob).hexdigest()
        with self._lock:
            last_version, last_sha = self.store.load()
            version = last_version if sha == last_sha and last_version > 0 else last_version + 1
            header = wire.make_header(
                source.params,
                source.metadata,
                robot=self.config.robot,
                version=version,
                run=run,
                joints=self._joints,
                act_mean=self._act_mean,
                act_rng=self._act_rng,
                policy_sha256=sha,
            )
            message = wire.encode(header, blob, self.key)
            self.store.save(version, sha)
            self._latest = message
            self._publisher.put(message)
        return version

    def close(self) -> None:
        self._queryable.undeclare()
        self._publisher.undeclare()
        self.session.close()


def stream(
    run_dir: Path,
    config: StreamConfig,
    key: bytes | None,
    *,
    follow: bool,
    stop: threading.Event,
    on_publish: Callable[[int, PolicySource], None] | None = None,
) -> int:
    """Publish the run's policy (and with `follow`, every new one) until `stop` is set; returns the last version."""
    if not (run_dir / runs.CONFIG_FILE).is_file():
        raise ValueError(f"{run_dir} is not a dexsafe run directory (no {runs.CONFIG_FILE})")
    follower = RunFollower(run_dir)
    if not follow:
        source = final_policy(run_dir)
        if source is None:
            raise ValueError(f"{run_dir} has no final policy yet: wait for training, or stream it with --follow")
    publisher = PolicyPublisher(config, key)
    version = 0
    try:
        if not publisher.wait_for_bridge(config.match_timeout_s):
            print(
                f"dexsafe: no bridge subscribed to {publisher.keys.policy} yet; it will get the policy from "
                f"{publisher.keys.policy_latest} when it joins",
                flush=True,
            )
        pending = follower.new_policies() if follow else [source] if source is not None else []
        while True:
            for found in pending:
                version = publisher.publish(found, run=f"{found.metadata.get('run', '')}:{run_dir}")
                it = found.metadata.get("iteration", "?")
                print(
                    f"dexsafe: published v{version} (iteration {it}, {found.origin}) to {publisher.keys.policy}",
                    flush=True,
                )
                if on_publish is not None:
                    on_publish(version, found)
            if stop.wait(config.poll_s):
                break
            pending = follower.new_policies() if follow else []
    finally:
        publisher.close()
    return version


def stream_in_background(run_dir: Path, config: StreamConfig, key: bytes | None) -> Callable[[], None]:
    """`train --stream`: follow the run directory in a thread of the training process; returns `finish`,
    which publishes what is left (the final policy) and closes the session."""
    stop = threading.Event()
    errors: list[BaseException] = []

    def target() -> None:
        try:
            stream(run_dir, config, key, follow=True, stop=stop)
        except BaseException as e:  # reported by finish(): a broken stream must not kill training
            errors.append(e)
            log.error("policy stream stopped: %s", e)

    # The run directory gets its config.yaml only once train() starts: wait for it in the thread.
    def wait_then_stream() -> None:
        deadline = time.monotonic() + 600
        while not (run_dir / runs.CONFIG_FILE).is_file():
            if stop.wait(0.2) or time.monotonic() > deadline:
                return
        target()

    thread = threading.Thread(target=wait_then_stream, name="dexsafe-stream", daemon=True)
    thread.start()

    def finish() -> None:
        time.sleep(config.poll_s * 2)  # one more look at the run directory for the final policy
        stop.set()
        thread.join(timeout=30)
        if errors:
            print(f"dexsafe: the policy stream had stopped early: {errors[0]}", flush=True)

    return finish
