"""Demo files: round trips, determinism, the restricted DAPG unpickler, clipping and bad input."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.demos import (
    DemoEpisode,
    DemoSet,
    UnsafePickleError,
    episode_seed,
    generate_demos,
    load_dapg_pickle,
    load_demos,
    load_minari,
    rollout_expert,
    safe_unpickle,
    save_demos,
)


def make_episode(rng: np.random.Generator, length: int, with_state: bool = True, seed: int = -1) -> DemoEpisode:
    state = None
    if with_state:
        state = {
            "qpos": rng.normal(size=36),
            "qvel": rng.normal(size=36),
            "obj_pos": rng.normal(size=3),
            "target_pos": rng.normal(size=3),
        }
    return DemoEpisode(
        observations=rng.normal(size=(length, 39)),
        actions=rng.uniform(-1, 1, size=(length, 30)),
        rewards=rng.normal(size=length),
        init_state=state,
        success=bool(rng.integers(2)),
        seed=seed,
    )


def make_set() -> DemoSet:
    rng = np.random.default_rng(0)
    eps = [make_episode(rng, 5, seed=3), make_episode(rng, 1), make_episode(rng, 7, with_state=False)]
    return DemoSet(eps, {"generator": "test", "seed": 1, "env_id": "dexsafe/ConstrainedRelocate-v0"})


def assert_same(a: DemoSet, b: DemoSet) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.observations, y.observations)
        np.testing.assert_array_equal(x.actions, y.actions)
        np.testing.assert_array_equal(x.rewards, y.rewards)
        assert (x.success, x.seed) == (y.success, y.seed)
        assert (x.init_state is None) == (y.init_state is None)
        if x.init_state is not None:
            assert y.init_state is not None
            for k in x.init_state:
                np.testing.assert_array_equal(x.init_state[k], y.init_state[k])


# ---- files
@pytest.mark.parametrize("suffix", [".npz", ".safetensors"])
def test_round_trip_is_exact(tmp_path, suffix: str) -> None:
    demos = make_set()
    path = save_demos(tmp_path / f"d{suffix}", demos)
    loaded = load_demos(path)
    assert_same(demos, loaded)
    assert loaded.metadata["format_version"] == 1
    assert loaded.metadata["generator"] == "test"
    assert loaded.metadata["env_id"] == "dexsafe/ConstrainedRelocate-v0"


def test_npz_has_no_pickled_objects(tmp_path) -> None:
    path = save_demos(tmp_path / "d.npz", make_set())
    with np.load(path, allow_pickle=False) as z:
        assert {z[k].dtype.kind for k in z.files} <= {"f", "i", "b", "U"}


def test_misnamed_file_is_recognised_by_content(tmp_path) -> None:
    path = save_demos(tmp_path / "d.npz", make_set())
    renamed = path.rename(tmp_path / "d.bin")
    assert len(load_demos(renamed)) == 3


def test_flat_concatenates_episodes() -> None:
    demos = make_set()
    obs, act = demos.flat()
    assert obs.shape == (13, 39) and act.shape == (13, 30)  # 5 + 1 + 7 steps
    np.testing.assert_array_equal(obs[5], demos.episodes[1].observations[0])


def test_missing_file(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_demos(tmp_path / "nope.npz")


def test_unknown_format(tmp_path) -> None:
    path = tmp_path / "demos.npz"
    path.write_text("not a demo file")
    with pytest.raises(ValueError, match="unrecognised demo file"):
        load_demos(path)


def test_foreign_npz(tmp_path) -> None:
    path = tmp_path / "other.npz"
    np.savez(path, x=np.zeros(3))
    with pytest.raises(ValueError, match="metadata"):
        load_demos(path)


def test_newer_format_version_is_refused(tmp_path) -> None:
    path = save_demos(tmp_path / "d.npz", make_set())
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["metadata"] = np.array(str(arrays["metadata"]).replace('"format_version": 1', '"format_version": 99'))
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match="format version 99"):
        load_demos(path)


def test_bad_extension_on_save(tmp_path) -> None:
    with pytest.raises(ValueError, match=r"\.npz or \.safetensors"):
        save_demos(tmp_path / "d.pkl", make_set())


def test_bad_shapes() -> None:
    with pytest.raises(ValueError, match="actions must be"):
        DemoEpisode(np.zeros((4, 39)), np.zeros((3, 30)), np.zeros(4), None, True)


def test_out_of_range_actions_are_clipped_with_a_warning(tmp_path) -> None:
    demos = make_set()
    demos.episodes[0].actions[0, :3] = [1.5, -2.0, 1.0]  # two outside, one on the bound
    path = save_demos(tmp_path / "d.npz", demos)
    with pytest.warns(UserWarning, match="clipped 2 of 390 action components"):  # 13 steps * 30
        loaded = load_demos(path)
    np.testing.assert_array_equal(loaded.episodes[0].actions[0, :3], [1.0, -1.0, 1.0])


# ---- DAPG
def dapg_paths(rng: np.random.Generator, n: int = 2, length: int = 30) -> list[dict]:
    paths = []
    for _ in range(n):
        obs = rng.normal(size=(length, 39)).astype(np.float32)
        obs[:, -3:] = 0.01  # ball at the target every step: a success
        paths.append(
            {
                "observations": obs,
                "actions": rng.uniform(-1, 1, size=(length, 30)).astype(np.float32),
                "rewards": rng.normal(size=length),
                "init_state_dict": {
                    "qpos": rng.normal(size=36),
                    "qvel": np.zeros(36),
                    "obj_pos": np.array([0.1, 0.0, 0.035]),
                    "target_pos": np.array([0.0, 0.1, 0.2]),
                    "hand_qpos": np.zeros(30),
                },
            }
        )
    return paths


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_dapg_pickle_loads(tmp_path, protocol: int) -> None:
    paths = dapg_paths(np.random.default_rng(1))
    path = tmp_path / "relocate-v0_demos.pickle"
    path.write_bytes(pickle.dumps(paths, protocol=protocol))
    demos = load_demos(path)
    assert len(demos) == 2 and demos.metadata["generator"] == "dapg"
    ep = demos.episodes[1]
    np.testing.assert_array_equal(ep.observations, paths[1]["observations"])
    np.testing.assert_array_equal(ep.actions, paths[1]["actions"])
    np.testing.assert_array_equal(ep.initial_state_dict["obj_pos"], [0.1, 0.0, 0.035])
    assert ep.success


def test_dapg_numpy_scalars_load() -> None:
    data = pickle.dumps([{"x": np.float64(1.5), "n": np.int64(3)}], protocol=2)
    assert safe_unpickle(data) == [{"x": 1.5, "n": 3}]


class Payload:
    """Unpickling this runs os.system: the classic malicious pickle."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_malicious_pickle_is_refused_and_its_payload_never_runs(tmp_path) -> None:
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps([{"observations": Payload(str(marker))}], protocol=2))
    # sanity: the plain unpickler would run it
    assert not marker.exists()
    with pytest.raises(UnsafePickleError, match=r"refusing to unpickle global (posix|os|nt)\.system"):
        load_dapg_pickle(path)
    assert not marker.exists()
    with pytest.raises(UnsafePickleError):
        load_demos(path)  # the dispatching loader takes the same road
    assert not marker.exists()


def test_pickle_of_other_classes_is_refused() -> None:
    with pytest.raises(UnsafePickleError, match=r"collections\.OrderedDict"):
        safe_unpickle(pickle.dumps([__import__("collections").OrderedDict(a=1)], protocol=2))


def test_dapg_pickle_with_wrong_structure(tmp_path) -> None:
    path = tmp_path / "d.pkl"
    path.write_bytes(pickle.dumps({"observations": np.zeros((2, 39))}))
    with pytest.raises(ValueError, match="list of dicts"):
        load_dapg_pickle(path)


def test_dapg_actions_are_clipped(tmp_path) -> None:
    paths = dapg_paths(np.random.default_rng(2), n=1)
    paths[0]["actions"][3, 4] = 3.0
    path = tmp_path / "d.pkl"
    path.write_bytes(pickle.dumps(paths))
    with pytest.warns(UserWarning, match="clipped 1 of 900"):  # 30 steps * 30
        demos = load_dapg_pickle(path)
    assert demos.episodes[0].actions[3, 4] == 1.0


# ---- Minari
def test_minari_missing_gives_a_clear_error(monkeypatch) -> None:
    import importlib

    real = importlib.import_module

    def fake(name: str, *args, **kwargs):
        if name == "minari":
            raise ImportError("No module named 'minari'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(importlib, "import_module", fake)
    with pytest.raises(ImportError, match=r"dexsafe\[minari\]"):
        load_minari("D4RL/relocate/expert-v2")


# ---- generate
def test_episode_seeds_are_distinct_and_stable() -> None:
    seeds = [episode_seed(0, k) for k in range(50)]
    assert len(set(seeds)) == 50
    assert episode_seed(0, 3) == episode_seed(0, 3) != episode_seed(1, 3)


def test_generate_demos_bad_input() -> None:
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        generate_demos(0, seed=0)
    with pytest.raises(ValueError, match="max_attempts"):
        generate_demos(3, seed=0, max_attempts=2)


@pytest.mark.mujoco
def test_generate_demos_is_deterministic_and_replays(tmp_path) -> None:
    from service.task.env import ConstrainedRelocateEnv

    first = generate_demos(2, seed=5)
    second = generate_demos(2, seed=5)
    assert_same(first, second)
    assert all(e.success and len(e) == 200 for e in first)
    assert [e.seed for e in first] == [episode_seed(5, k) for k in range(first.metadata["attempts"])][:2]
    obs, act = first.flat()
    assert obs.shape == (400, 39) and act.shape == (400, 30)

    # the recorded initial state and actions replay the recorded observations exactly
    env = ConstrainedRelocateEnv()
    ep = first.episodes[1]
    o, _ = env.reset(options={"initial_state_dict": ep.initial_state_dict})
    replayed = [o]
    for a in ep.actions[:-1]:
        replayed.append(env.step(a)[0])
    np.testing.assert_array_equal(np.array(replayed), ep.observations)

    loaded = load_demos(save_demos(tmp_path / "d.safetensors", first))
    assert_same(first, loaded)


@pytest.mark.mujoco
def test_progress_bar_is_drawn_on_a_terminal_only(monkeypatch) -> None:
    """A sweep's log file gets no carriage-return bar; a terminal does."""
    import io
    import sys

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    for stream, drawn in ((io.StringIO(), False), (Terminal(), True)):
        monkeypatch.setattr(sys, "stderr", stream)
        generate_demos(1, seed=5, progress=True)
        assert ("demos:" in stream.getvalue()) is drawn


@pytest.mark.mujoco
def test_action_noise_perturbs_what_runs_and_records_the_expert() -> None:
    """DART: the episode records the expert's clean actions; the environment ran clip(a + sigma * z, -1, 1)
    with z from the generator seeded (seed, 1). Replaying the perturbed actions reproduces the recorded
    observations bit for bit; replaying the recorded (clean) ones does not."""
    from service.task.env import ConstrainedRelocateEnv
    from service.task.expert import ScriptedExpert

    sigma, seed = 0.02, episode_seed(3, 0)
    env = ConstrainedRelocateEnv()
    episode, _ = rollout_expert(env, ScriptedExpert(), seed, action_noise=sigma)
    z = np.random.default_rng([seed, 1]).standard_normal(episode.actions.shape)
    executed = np.clip(episode.actions + sigma * z, -1.0, 1.0)

    def replay(actions: np.ndarray) -> np.ndarray:
        o, _ = env.reset(options={"initial_state_dict": episode.initial_state_dict})
        out = [o]
        for a in actions[:-1]:
            out.append(env.step(a)[0])
        return np.array(out)

    np.testing.assert_array_equal(replay(executed), episode.observations)
    assert not np.array_equal(replay(episode.actions), episode.observations)
    # the recorded actions are the expert's: within [-1, 1] and not the executed ones
    assert np.abs(episode.actions).max() <= 1.0 and not np.array_equal(episode.actions, executed)
    with pytest.raises(ValueError, match="action_noise must be >= 0"):
        rollout_expert(env, ScriptedExpert(), seed, action_noise=-0.1)


@pytest.mark.mujoco
def test_generate_demos_runs_out_of_attempts(monkeypatch) -> None:
    import service.demos.generate as demos_module

    real = demos_module.rollout_expert

    def failing(env, expert, seed, action_noise=0.0):
        episode, stats = real(env, expert, seed, action_noise)
        return DemoEpisode(
            episode.observations, episode.actions, episode.rewards, episode.init_state, False, seed
        ), stats

    monkeypatch.setattr(demos_module, "rollout_expert", failing)
    with pytest.raises(RuntimeError, match="collected 0 of 1 successful demos in 2 attempts"):
        generate_demos(1, seed=0, max_attempts=2)
    kept = generate_demos(1, seed=0, only_successful=False)
    assert len(kept) == 1 and not kept.episodes[0].success


@pytest.mark.mujoco
def test_demos_main_smoke(tmp_path) -> None:
    """Smoke test: only checks that the `dexsafe demos` entry point writes a loadable file and a summary."""
    from service.demos.cli import demos_main

    summary = demos_main(episodes=1, out=tmp_path / "demos.npz", seed=0, keep_failed=False)
    assert summary["episodes"] == 1 and summary["steps"] == 200
    assert len(load_demos(tmp_path / "demos.npz")) == 1
    with pytest.raises(ValueError, match="--out must end in"):
        demos_main(episodes=1, out=tmp_path / "demos.pkl", seed=0, keep_failed=False)


@settings(max_examples=20, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 6), min_size=0, max_size=4),
    suffix=st.sampled_from([".npz", ".safetensors"]),
    seed=st.integers(0, 2**31),
)
def test_round_trip_property(tmp_path_factory, lengths: list[int], suffix: str, seed: int) -> None:
    """Any episode lengths (including an empty set) survive save and load bit for bit."""
    rng = np.random.default_rng(seed)
    demos = DemoSet([make_episode(rng, n, with_state=bool(n % 2), seed=n) for n in lengths], {"seed": seed})
    path = tmp_path_factory.mktemp("rt") / f"d{suffix}"
    assert_same(demos, load_demos(save_demos(path, demos)))
