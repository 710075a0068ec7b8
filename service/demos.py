"""Demonstrations for behaviour cloning (issue 5): generate them with the scripted expert, save, load.

File format (version 1; the same arrays in either container, chosen by the file's extension):
- `.npz`, written with `np.savez_compressed` and read with `allow_pickle=False`; the metadata is a JSON
  string in the 0-d unicode array `metadata`;
- `.safetensors`, the metadata JSON under the header key `dexsafe`.
Arrays (E episodes, N = sum of their lengths L_e; every float array float64):

    observations     [N, 39]   obs before each action, episodes back to back
    actions          [N, 30]   action taken, in [-1, 1]
    rewards          [N]       reward of that step
    lengths          [E] int64 steps of each episode (its slice of the arrays above)
    init_qpos        [E, 36]   \\
    init_qvel        [E, 36]    | the state right after reset, as `set_env_state` / reset's
    init_obj_pos     [E, 3]     | options={"initial_state_dict": ...} take it; NaN where unknown
    init_target_pos  [E, 3]    /
    has_init_state   [E] bool  false for sources without initial states (Minari)
    success          [E] bool  episode success: more than 25 steps with |ball - target| < 0.1
    seeds            [E] int64 reset seed of the episode, -1 where unknown

Metadata keys: format ("dexsafe-demos"), format_version, generator, seed, env_id, plus free-form extras.

Readers for other sources return the same `DemoSet`: `load_dapg_pickle` (the DAPG authors' demonstration
pickles, through an unpickler that only rebuilds numpy arrays) and `load_minari` (needs the `minari` extra).
Every loader clips actions to [-1, 1] and says how many it clipped in a warning.
"""

from __future__ import annotations

import importlib
import io
import json
import pickle
import time
import warnings
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.expert import ExpertGains, ScriptedExpert

Array = NDArray[np.float64]

FORMAT = "dexsafe-demos"
FORMAT_VERSION = 1
OBS_DIM, ACT_DIM, NQ = 39, 30, 36
#: Episode success: more than this many steps with the ball within 0.1 m of the target.
SUCCESS_MIN_STEPS = 25
STATE_KEYS = ("qpos", "qvel", "obj_pos", "target_pos")
STATE_DIMS = {"qpos": NQ, "qvel": NQ, "obj_pos": 3, "target_pos": 3}
ARRAY_KEYS = (
    "observations",
    "actions",
    "rewards",
    "lengths",
    "init_qpos",
    "init_qvel",
    "init_obj_pos",
    "init_target_pos",
    "has_init_state",
    "success",
    "seeds",
)


# ---- data
@dataclass(frozen=True)
class DemoEpisode:
    """One demonstration. Shapes: observations [L, 39], actions [L, 30], rewards [L].

    `init_state` holds qpos [36], qvel [36], obj_pos [3], target_pos [3] (None when the source lacks it).
    """

    observations: Array
    actions: Array
    rewards: Array
    init_state: dict[str, Array] | None
    success: bool
    seed: int = -1

    def __post_init__(self) -> None:
        n = len(self.observations)
        if self.observations.shape != (n, OBS_DIM):
            raise ValueError(f"observations must be [L, {OBS_DIM}], got {self.observations.shape}")
        if self.actions.shape != (n, ACT_DIM):
            raise ValueError(f"actions must be [L, {ACT_DIM}] with L = {n} observations, got {self.actions.shape}")
        if self.rewards.shape != (n,):
            raise ValueError(f"rewards must be [L] with L = {n}, got {self.rewards.shape}")
        if self.init_state is not None:
            for key, dim in STATE_DIMS.items():
                if key not in self.init_state:
                    raise ValueError(f"init_state lacks {key!r} (needs {', '.join(STATE_KEYS)})")
                if np.shape(self.init_state[key]) != (dim,):
                    raise ValueError(f"init_state[{key!r}] must be [{dim}], got {np.shape(self.init_state[key])}")

    def __len__(self) -> int:
        return len(self.observations)

    @property
    def initial_state_dict(self) -> dict[str, Array]:
        """What `env.reset(options={"initial_state_dict": ...})` takes to replay this episode."""
        if self.init_state is None:
            raise ValueError("this episode has no initial state (its source did not record one)")
        return {k: np.array(v, dtype=np.float64) for k, v in self.init_state.items()}


@dataclass
class DemoSet:
    """A list of demonstrations and the metadata of where they came from."""

    episodes: list[DemoEpisode]
    metadata: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.episodes)

    def __iter__(self) -> Iterator[DemoEpisode]:
        return iter(self.episodes)

    @property
    def num_steps(self) -> int:
        return sum(len(e) for e in self.episodes)

    @property
    def success_rate(self) -> float:
        return float(np.mean([e.success for e in self.episodes])) if self.episodes else 0.0

    def flat(self) -> tuple[Array, Array]:
        """(observations [N, 39], actions [N, 30]) of all episodes back to back, for behaviour cloning."""
        if not self.episodes:
            return np.zeros((0, OBS_DIM)), np.zeros((0, ACT_DIM))
        return (
            np.concatenate([e.observations for e in self.episodes]),
            np.concatenate([e.actions for e in self.episodes]),
        )


def _episode(
    observations: Any,
    actions: Any,
    rewards: Any,
    init_state: dict[str, Any] | None,
    success: bool,
    seed: int = -1,
) -> DemoEpisode:
    state = None
    if init_state is not None:
        state = {k: np.asarray(init_state[k], dtype=np.float64).reshape(-1) for k in STATE_KEYS if k in init_state}
    return DemoEpisode(
        observations=np.asarray(observations, dtype=np.float64),
        actions=np.asarray(actions, dtype=np.float64),
        rewards=np.asarray(rewards, dtype=np.float64).reshape(-1),
        init_state=state,
        success=bool(success),
        seed=int(seed),
    )


def clip_actions(demos: DemoSet, source: str) -> DemoSet:
    """Clip every action to [-1, 1] (the env's action space), warning with the count when any was outside."""
    outside = sum(int(np.count_nonzero(np.abs(e.actions) > 1.0)) for e in demos.episodes)
    if outside:
        total = sum(e.actions.size for e in demos.episodes)
        warnings.warn(
            f"{source}: clipped {outside} of {total} action components outside [-1, 1]",
            UserWarning,
            stacklevel=3,
        )
        demos.episodes = [
            DemoEpisode(e.observations, np.clip(e.actions, -1.0, 1.0), e.rewards, e.init_state, e.success, e.seed)
            for e in demos.episodes
        ]
    return demos


# ---- save/load
def _to_arrays(demos: DemoSet) -> dict[str, NDArray[Any]]:
    eps = demos.episodes
    obs, act = demos.flat()

    def state(key: str) -> Array:
        rows = [e.init_state[key] if e.init_state is not None else np.full(STATE_DIMS[key], np.nan) for e in eps]
        return np.asarray(rows, dtype=np.float64).reshape(len(eps), STATE_DIMS[key])

    return {
        "observations": obs,
        "actions": act,
        "rewards": np.concatenate([e.rewards for e in eps]) if eps else np.zeros(0),
        "lengths": np.array([len(e) for e in eps], dtype=np.int64),
        **{f"init_{k}": state(k) for k in STATE_KEYS},
        "has_init_state": np.array([e.init_state is not None for e in eps], dtype=bool),
        "success": np.array([e.success for e in eps], dtype=bool),
        "seeds": np.array([e.seed for e in eps], dtype=np.int64),
    }


def _from_arrays(arrays: dict[str, NDArray[Any]], metadata: dict[str, Any], path: Path) -> DemoSet:
    missing = [k for k in ARRAY_KEYS if k not in arrays]
    if missing:
        raise ValueError(f"{path}: not a dexsafe demo file, missing arrays {missing}")
    if metadata.get("format") != FORMAT:
        raise ValueError(f"{path}: metadata format is {metadata.get('format')!r}, expected {FORMAT!r}")
    if metadata.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: demo format version {metadata.get('format_version')!r}; "
            f"this dexsafe reads version {FORMAT_VERSION}"
        )
    lengths = arrays["lengths"]
    if int(lengths.sum()) != len(arrays["observations"]):
        raise ValueError(
            f"{path}: episode lengths sum to {int(lengths.sum())}, but there are "
            f"{len(arrays['observations'])} observations"
        )
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    episodes = []
    for i in range(len(lengths)):
        sl = slice(int(bounds[i]), int(bounds[i + 1]))
        state = {k: arrays[f"init_{k}"][i] for k in STATE_KEYS} if arrays["has_init_state"][i] else None
        episodes.append(
            _episode(
                arrays["observations"][sl],
                arrays["actions"][sl],
                arrays["rewards"][sl],
                state,
                bool(arrays["success"][i]),
                int(arrays["seeds"][i]),
            )
        )
    return DemoSet(episodes, metadata)


def save_demos(path: str | Path, demos: DemoSet) -> Path:
    """Write `demos` to `path` (.npz or .safetensors; see the module docstring for the layout)."""
    path = Path(path)
    metadata = {**demos.metadata, "format": FORMAT, "format_version": FORMAT_VERSION}
    arrays = _to_arrays(demos)
    text = json.dumps(metadata, sort_keys=True)
    if path.suffix == ".npz":
        with path.open("wb") as f:
            np.savez_compressed(f, **{"metadata": np.array(text), **arrays})
    elif path.suffix == ".safetensors":
        from safetensors.numpy import save_file

        save_file({k: np.ascontiguousarray(v) for k, v in arrays.items()}, str(path), metadata={"dexsafe": text})
    else:
        raise ValueError(f"demo file must end in .npz or .safetensors, got {path.name!r}")
    return path


def _sniff(path: Path) -> str:
    """Container of a file by its first bytes: 'npz', 'pickle', 'safetensors' or 'unknown'."""
    with path.open("rb") as f:
        head = f.read(16)
    if head.startswith(b"PK\x03\x04"):
        return "npz"
    # safetensors: an 8-byte little-endian header length, then the JSON header
    if len(head) >= 9 and head[8:9] == b"{" and int.from_bytes(head[:8], "little") < 100_000_000:
        return "safetensors"
    if head[:1] == b"\x80" and 2 <= head[1] <= pickle.HIGHEST_PROTOCOL:  # PROTO opcode, protocols 2+
        return "pickle"
    return "unknown"


def load_demos(path: str | Path) -> DemoSet:
    """Read a dexsafe demo file (.npz, .safetensors) or a DAPG demonstration pickle (.pkl, .pickle).

    The container is recognised by its content, so a misnamed file still loads; anything else is a ValueError.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"demo file {path} does not exist")
    kind = _sniff(path)
    if kind == "pickle" or path.suffix in (".pkl", ".pickle"):
        return load_dapg_pickle(path)
    if kind == "npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except ValueError as e:  # object arrays need pickle, which we refuse
            raise ValueError(f"{path}: the npz holds object arrays, which dexsafe does not unpickle ({e})") from e
        except (zipfile.BadZipFile, EOFError, OSError) as e:  # a truncated or corrupted archive
            raise ValueError(f"{path}: unreadable npz file ({type(e).__name__}: {e})") from None
        if "metadata" not in arrays:
            raise ValueError(f"{path}: not a dexsafe demo file (npz without a 'metadata' entry)")
        metadata = json.loads(str(arrays.pop("metadata")))
    elif kind == "safetensors":
        from safetensors import safe_open

        try:
            with safe_open(str(path), framework="numpy") as f:
                arrays = {k: f.get_tensor(k) for k in f.keys()}
                header = f.metadata() or {}
        except Exception as e:
            raise ValueError(f"{path}: unreadable safetensors file ({e})") from e
        if "dexsafe" not in header:
            raise ValueError(f"{path}: safetensors file without dexsafe metadata (header key 'dexsafe')")
        metadata = json.loads(header["dexsafe"])
    else:
        raise ValueError(f"{path}: unrecognised demo file (expected a dexsafe .npz/.safetensors file or a DAPG pickle)")
    return clip_actions(_from_arrays(arrays, metadata, path), str(path))


# ---- DAPG
#: The only globals a DAPG demo pickle may name: numpy's array and scalar reconstruction, in both the numpy 1
#: (`numpy.core`) and numpy 2 (`numpy._core`) spellings, and `_codecs.encode`, which pickle protocol 2 uses to
#: store bytes (an array's raw data) and which only turns a str into bytes.
SAFE_PICKLE_GLOBALS = frozenset(
    {
        (f"numpy.{core}.{mod}", name)
        for core in ("core", "_core")
        for mod, name in (
            ("multiarray", "_reconstruct"),
            ("multiarray", "scalar"),
            ("numeric", "_frombuffer"),
        )
    }
    | {("numpy", "ndarray"), ("numpy", "dtype"), ("_codecs", "encode")}
)


class UnsafePickleError(pickle.UnpicklingError, ValueError):
    """A pickle named a global outside SAFE_PICKLE_GLOBALS; nothing it referenced was imported or called.

    A ValueError too: to the command line it is bad input, reported in one line like every other."""


class NumpyOnlyUnpickler(pickle.Unpickler):
    """Unpickler that rebuilds numpy arrays, lists, dicts and plain values, and refuses every other global.

    A pickle runs code only through the globals it names (a `__reduce__` returns a callable and its
    arguments), so refusing each global outside the allow-list in `find_class` stops a payload before it runs.
    """

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) not in SAFE_PICKLE_GLOBALS:
            raise UnsafePickleError(
                f"refusing to unpickle global {module}.{name}: demo pickles may only contain numpy arrays "
                "(allowed: " + ", ".join(sorted(f"{m}.{n}" for m, n in SAFE_PICKLE_GLOBALS)) + ")"
            )
        if module.startswith("numpy.core."):  # numpy 2 moved numpy.core to numpy._core (with a warning)
            try:
                importlib.import_module("numpy._core")
                module = "numpy._core." + module.removeprefix("numpy.core.")
            except ImportError:
                pass
        return super().find_class(module, name)


def safe_unpickle(data: bytes) -> Any:
    """`pickle.loads` restricted to numpy arrays (see NumpyOnlyUnpickler)."""
    # latin1: numpy's advice for arrays in Python 2 pickles; Python 3 pickles are unaffected
    return NumpyOnlyUnpickler(io.BytesIO(data), encoding="latin1").load()


def _success_from_obs(obs: Array) -> bool:
    """Episode success from relocate observations [L, 39], whose last three entries are ball - target."""
    return int(np.sum(np.linalg.norm(obs[:, -3:], axis=1) < 0.1)) > SUCCESS_MIN_STEPS


def load_dapg_pickle(path: str | Path) -> DemoSet:
    """Read a DAPG demonstration pickle: a list of dicts with observations, actions, rewards, init_state_dict.

    Episode success is recomputed from the observations (their last 3 entries are ball - target).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"demo file {path} does not exist")
    try:
        raw = safe_unpickle(path.read_bytes())
    except UnsafePickleError as e:
        raise UnsafePickleError(f"{path}: {e}") from None
    except Exception as e:  # a truncated or garbled pickle fails in any of the unpickler's ways
        raise ValueError(f"{path}: not a readable pickle ({type(e).__name__}: {e})") from None
    if not isinstance(raw, list) or not all(isinstance(p, dict) for p in raw):
        raise ValueError(f"{path}: a DAPG demo pickle holds a list of dicts, got {type(raw).__name__}")
    episodes = []
    for i, p in enumerate(raw):
        missing = [k for k in ("observations", "actions", "rewards") if k not in p]
        if missing:
            raise ValueError(f"{path}: episode {i} lacks {missing}")
        state = p.get("init_state_dict")
        if state is not None and not all(k in state for k in STATE_KEYS):
            raise ValueError(f"{path}: episode {i}'s init_state_dict lacks some of {STATE_KEYS}")
        obs = np.asarray(p["observations"], dtype=np.float64)
        success = _success_from_obs(obs) if obs.ndim == 2 else False
        episodes.append(_episode(obs, p["actions"], p["rewards"], state, success))
    metadata = {"generator": "dapg", "source": str(path), "seed": None, "env_id": None}
    return clip_actions(DemoSet(episodes, metadata), str(path))


# ---- Minari
def load_minari(dataset_id: str, download: bool = False) -> DemoSet:
    """Read a Minari dataset (e.g. "D4RL/relocate/expert-v2") as a DemoSet; needs `dexsafe[minari]`.

    Minari episodes carry no MuJoCo initial state, so `init_state` is None for all of them.
    """
    try:
        minari = importlib.import_module("minari")
    except ImportError as e:
        raise ImportError(
            "loading Minari datasets needs the optional dependency minari: pip install 'dexsafe[minari]'"
        ) from e
    dataset = minari.load_dataset(dataset_id, download=download)
    episodes = []
    for ep in dataset.iterate_episodes():
        obs = np.asarray(ep.observations, dtype=np.float64)[: len(ep.actions)]  # Minari stores L+1 observations
        success = _success_from_obs(obs)
        episodes.append(_episode(obs, ep.actions, ep.rewards, None, success))
    metadata = {"generator": "minari", "source": dataset_id, "seed": None, "env_id": None}
    return clip_actions(DemoSet(episodes, metadata), f"minari:{dataset_id}")


# ---- generate
def episode_seed(seed: int, k: int) -> int:
    """Reset seed of attempt k of a run seeded `seed` (independent streams via numpy's SeedSequence)."""
    return int(np.random.SeedSequence([seed, k]).generate_state(1, dtype=np.uint32)[0])


def rollout_expert(
    env: Any, expert: ScriptedExpert, seed: int, action_noise: float = 0.0
) -> tuple[DemoEpisode, dict[str, Any]]:
    """One seeded episode of the expert in `env`; returns the episode and stats (violations, lift step).

    With `action_noise` = sigma > 0 the environment executes clip(a + sigma * N(0, I), -1, 1) while the episode
    records the expert's own action a (DART, Laskey et al. 2017): the expert then demonstrates how to recover
    from the perturbed states a noisy learner will visit, instead of only its own narrow path. The noise is
    seeded from (seed, 1), so the same arguments give the same episode.
    """
    if not action_noise >= 0:
        raise ValueError(f"action_noise must be >= 0, got {action_noise}")
    noise_rng = np.random.default_rng([seed, 1])
    obs, _ = env.reset(seed=seed)
    full = env.get_env_state()
    state = {k: np.asarray(full[k], dtype=np.float64).copy() for k in STATE_KEYS}
    expert.reset(env)
    observations, actions, rewards = [], [], []
    violations, lift_step, success_steps = 0, None, 0
    for t in range(env.horizon):
        action = expert.act(env)
        observations.append(obs)
        actions.append(action)
        if action_noise > 0:
            action = np.clip(action + action_noise * noise_rng.standard_normal(action.shape), -1.0, 1.0)
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        violations += info["violations"]
        success_steps += bool(info["success"])
        if lift_step is None and env.ball_pos[2] > env.constraint.lift_height:
            lift_step = t
        if terminated or truncated:
            break
    episode = _episode(observations, actions, rewards, state, success_steps > SUCCESS_MIN_STEPS, seed)
    stats = {"violations": violations, "lift_step": lift_step, "success_steps": success_steps}
    return episode, stats


def _default_env() -> Any:
    from service.env import ConstrainedRelocateEnv

    return ConstrainedRelocateEnv()


def generate_demos(
    episodes: int,
    seed: int = 0,
    only_successful: bool = True,
    max_attempts: int | None = None,
    gains: ExpertGains | None = None,
    env_factory: Callable[[], Any] | None = None,
    progress: bool = False,
    action_noise: float = 0.0,
) -> DemoSet:
    """Roll out the scripted expert until `episodes` demos are collected (only successful ones by default).

    `action_noise` perturbs the executed actions, not the recorded ones (see `rollout_expert`).

    Attempt k resets with `episode_seed(seed, k)`, so the same arguments give identical demos. With
    `only_successful`, failed attempts are skipped, up to `max_attempts` attempts in all (default
    2 * episodes + 10); running out raises a RuntimeError.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    limit = max_attempts if max_attempts is not None else 2 * episodes + 10
    if limit < episodes:
        raise ValueError(f"max_attempts ({limit}) must be >= episodes ({episodes})")
    env = (env_factory or _default_env)()
    expert = ScriptedExpert(gains)
    kept: list[DemoEpisode] = []
    attempts = 0
    bar = _progress(episodes, progress)
    try:
        while len(kept) < episodes:
            if attempts >= limit:
                raise RuntimeError(
                    f"collected {len(kept)} of {episodes} successful demos in {attempts} attempts "
                    f"(max_attempts={limit}); raise max_attempts or pass only_successful=False"
                )
            episode, _ = rollout_expert(env, expert, episode_seed(seed, attempts), action_noise)
            attempts += 1
            bar.set_postfix(attempts=attempts, refresh=False)
            if episode.success or not only_successful:
                kept.append(episode)
                bar.update(1)
    finally:
        bar.close()
        env.close()
    metadata = {
        "generator": f"{ScriptedExpert.__module__}.{ScriptedExpert.__qualname__}",
        "gains": asdict(expert.gains),
        "seed": seed,
        "env_id": _env_id(env),
        "attempts": attempts,
        "only_successful": only_successful,
        "action_noise": action_noise,
        "seed_rule": "attempt k resets with SeedSequence([seed, k]).generate_state(1, uint32)[0]",
    }
    return DemoSet(kept, metadata)


def _env_id(env: Any) -> str | None:
    spec = getattr(env, "spec", None)
    if spec is not None:
        return str(spec.id)
    from service.env import ENV_ID, ConstrainedRelocateEnv

    return ENV_ID if isinstance(env, ConstrainedRelocateEnv) else type(env).__qualname__


def _progress(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc="demos", unit="ep", disable=not enabled)


def demos_main(episodes: int, out: str | Path, seed: int = 0, keep_failed: bool = False) -> dict[str, Any]:
    """`dexsafe demos`: generate `episodes` expert demos, save them to `out`, return a summary."""
    out = Path(out)
    if out.suffix not in (".npz", ".safetensors"):
        raise ValueError(f"--out must end in .npz or .safetensors, got {out.name!r}")
    if not out.parent.is_dir():  # found out now, not after minutes of generating
        raise ValueError(f"--out {out}: the folder {out.parent} does not exist")
    if out.is_dir():
        raise ValueError(f"--out {out} is a directory")
    start = time.perf_counter()
    demos = generate_demos(episodes, seed, only_successful=not keep_failed, progress=True)
    save_demos(out, demos)
    seconds = time.perf_counter() - start
    return {
        "path": str(out),
        "episodes": len(demos),
        "attempts": demos.metadata["attempts"],
        "success_rate": demos.success_rate,
        "steps": demos.num_steps,
        "seconds": round(seconds, 2),
        "seconds_per_demo": round(seconds / len(demos), 3),
    }
