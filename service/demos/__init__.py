"""Demonstrations for behaviour cloning: the data types, dexsafe's demo files, the DAPG and Minari readers, and
generation with the scripted expert.

- `episodes`: `DemoEpisode` and `DemoSet`, shapes checked once, actions clipped to [-1, 1];
- `files`: dexsafe's file format (.npz / .safetensors, never pickle) and `load_demos`, which reads any source;
- `unpickle` and `dapg`: the DAPG authors' pickles, through an unpickler that only rebuilds numpy arrays;
- `minari`: Minari datasets (the optional `minari` extra);
- `generate`: seeded scripted-expert episodes; `cache`: the run's demonstrations, generated once and cached;
- `cli`: `dexsafe demos`.
"""

from service.demos.dapg import load_dapg_pickle
from service.demos.episodes import DemoEpisode, DemoSet, clip_actions
from service.demos.files import load_demos, save_demos
from service.demos.generate import episode_seed, generate_demos, rollout_expert
from service.demos.minari import load_minari
from service.demos.unpickle import NumpyOnlyUnpickler, UnsafePickleError, safe_unpickle

__all__ = [
    "DemoEpisode",
    "DemoSet",
    "NumpyOnlyUnpickler",
    "UnsafePickleError",
    "clip_actions",
    "episode_seed",
    "generate_demos",
    "load_dapg_pickle",
    "load_demos",
    "load_minari",
    "rollout_expert",
    "safe_unpickle",
    "save_demos",
]
