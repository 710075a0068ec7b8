"""What a learner is between two updates, and all a resume needs: the three networks (the policy with its
observation normaliser), the value fits' Adam states, the learner's RNG and the iteration count.

The update (`learner.learner.Learner`) reads and changes this state; this module builds it from a seed and
turns it into flat numpy arrays plus JSON-able metadata and back, exactly (a checkpoint: see
`service/training/runs.py`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from learner.config import LearnerConfig
from learner.lagrangian import MultiplierState
from learner.networks import GaussianPolicy, ValueNet

STATE_FORMAT = "dexsafe-learner-state"
STATE_VERSION = 1


@dataclass(eq=False)
class LearnerState:
    obs_dim: int
    act_dim: int
    seed: int
    config: LearnerConfig
    policy: GaussianPolicy
    value: ValueNet
    cost_value: ValueNet
    value_opt: torch.optim.Adam
    cost_value_opt: torch.optim.Adam
    generator: torch.Generator
    iteration: int = 0
    #: the Lagrangian learners' multiplier and its PID terms (unused by TRPO, TRPO-RP and CPO)
    multiplier: MultiplierState = field(default_factory=MultiplierState)
    #: the previous batch's J_C (NaN before the first update), for the realized change of J_C
    last_j_c: float = float("nan")
    #: the previous step's predicted change of J_C before calibration (NaN: no step taken), and the last
    #: `cost_prediction_window` (predicted, realized) pairs (`learner.calibration`; empty while it is off)
    last_cost_predicted: float = float("nan")
    prediction_pairs: list[tuple[float, float]] = field(default_factory=list)

    @classmethod
    def initial(cls, obs_dim: int, act_dim: int, config: LearnerConfig, seed: int) -> LearnerState:
        """The state before any update, a function of (dims, config, seed) only."""
        if obs_dim < 1 or act_dim < 1:
            raise ValueError(f"obs_dim and act_dim must be >= 1, got {obs_dim} and {act_dim}")
        seed = int(seed)
        # Initialise from a private copy of torch's RNG so constructing a learner never disturbs global state.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            policy = GaussianPolicy(obs_dim, act_dim, config.policy_hidden, config.init_log_std, config.obs_clip)
            value = ValueNet(obs_dim, config.value_hidden)
            cost_value = ValueNet(obs_dim, config.value_hidden)
        return cls(
            obs_dim,
            act_dim,
            seed,
            config,
            policy,
            value,
            cost_value,
            # Fused Adam: the same update in one kernel per step; ~20 % faster value fits on CPU.
            torch.optim.Adam(value.parameters(), lr=config.value_lr, fused=True),
            torch.optim.Adam(cost_value.parameters(), lr=config.value_lr, fused=True),
            torch.Generator().manual_seed(seed + 1),
            multiplier=MultiplierState(lam=config.lambda_init),
        )

    def _modules(self) -> tuple[tuple[str, torch.nn.Module], ...]:
        return (("policy", self.policy), ("value", self.value), ("cost_value", self.cost_value))

    def _optimizers(self) -> tuple[tuple[str, torch.optim.Adam], ...]:
        return (("value_opt", self.value_opt), ("cost_value_opt", self.cost_value_opt))

    def to_arrays(self) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
        """(arrays, metadata) for an exact resume: arrays is a flat dict of numpy arrays (safetensors-ready, see
        `policy_io.arrays_to_bytes`); metadata is small and JSON-able."""
        arrays: dict[str, NDArray[Any]] = {}
        for prefix, module in self._modules():
            for key, tensor in module.state_dict().items():
                arrays[f"{prefix}.{key}"] = tensor.detach().numpy().copy()
        opt_groups = {}
        for prefix, opt in self._optimizers():
            state = opt.state_dict()
            for idx, per_param in state["state"].items():
                for key, tensor in per_param.items():
                    arrays[f"{prefix}.{idx}.{key}"] = torch.as_tensor(tensor).detach().numpy().copy()
            opt_groups[prefix] = state["param_groups"]
        arrays["generator"] = self.generator.get_state().numpy().copy()
        metadata = {
            "format": STATE_FORMAT,
            "version": STATE_VERSION,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "seed": self.seed,
            "iteration": self.iteration,
            "multiplier": self.multiplier.to_dict(),
            "last_j_c": None if np.isnan(self.last_j_c) else self.last_j_c,
            "last_cost_predicted": None if np.isnan(self.last_cost_predicted) else self.last_cost_predicted,
            "prediction_pairs": [list(pair) for pair in self.prediction_pairs],
            "config": self.config.model_dump(mode="json"),
            "optimizer_param_groups": opt_groups,
        }
        return arrays, metadata

    def load_arrays(self, arrays: dict[str, NDArray[Any]], metadata: dict[str, Any]) -> None:
        """Restore `to_arrays()` in place; raises ValueError if it belongs to a learner of another shape."""
        if metadata.get("format") != STATE_FORMAT or metadata.get("version") != STATE_VERSION:
            raise ValueError(
                f"not a {STATE_FORMAT} v{STATE_VERSION} state: {metadata.get('format')!r} v{metadata.get('version')!r}"
            )
        if (metadata["obs_dim"], metadata["act_dim"]) != (self.obs_dim, self.act_dim):
            raise ValueError(
                f"state is for obs/act dims {metadata['obs_dim']}/{metadata['act_dim']}, "
                f"this learner has {self.obs_dim}/{self.act_dim}"
            )
        for prefix, module in self._modules():
            loaded = {}
            for key, tensor in module.state_dict().items():
                name = f"{prefix}.{key}"
                if name not in arrays or tuple(arrays[name].shape) != tuple(tensor.shape):
                    got = None if name not in arrays else arrays[name].shape
                    raise ValueError(f"state array {name}: expected shape {tuple(tensor.shape)}, got {got}")
                loaded[key] = torch.from_numpy(np.array(arrays[name]))
            module.load_state_dict(loaded)
        for prefix, opt in self._optimizers():
            per_param: dict[int, dict[str, torch.Tensor]] = {}
            for name, value in arrays.items():
                if name.startswith(prefix + "."):
                    _, idx, key = name.split(".", 2)
                    per_param.setdefault(int(idx), {})[key] = torch.from_numpy(np.array(value))
            opt.load_state_dict({"state": per_param, "param_groups": metadata["optimizer_param_groups"][prefix]})
        self.generator.set_state(torch.from_numpy(np.array(arrays["generator"], dtype=np.uint8)))
        self.iteration = int(metadata["iteration"])
        # States written before the Lagrangian learners (commit 63ee6c6 and earlier) have neither: those runs'
        # algorithms never read the multiplier, and the first resumed row has no realized change of J_C.
        saved = metadata.get("multiplier")
        self.multiplier = MultiplierState.from_dict(saved) if saved else MultiplierState(lam=self.config.lambda_init)
        last = metadata.get("last_j_c")
        self.last_j_c = float("nan") if last is None else float(last)
        # States written before the calibration (2026-12-25) have neither; their runs never read them.
        predicted = metadata.get("last_cost_predicted")
        self.last_cost_predicted = float("nan") if predicted is None else float(predicted)
        self.prediction_pairs = [(float(p), float(r)) for p, r in metadata.get("prediction_pairs", [])]
