"""Networks, GAE, TRPO / TRPO-RP / CPO and behaviour cloning. Pure numpy/torch: no ray, no zenoh."""

from learner.batch import Batch, Episode
from learner.bc import BCResult, behaviour_clone
from learner.config import BCConfig, LearnerConfig
from learner.cpo import CpoCase, CpoSolution, cpo_step
from learner.gae import bootstrap_next_values, gae
from learner.learner import Learner, UpdateMetrics
from learner.networks import GaussianPolicy, NumpyPolicy, PolicySample, ValueNet
from learner.policy_io import load_policy, policy_from_bytes, policy_to_bytes, save_policy

__all__ = [
    "BCConfig",
    "BCResult",
    "Batch",
    "CpoCase",
    "CpoSolution",
    "Episode",
    "GaussianPolicy",
    "Learner",
    "LearnerConfig",
    "NumpyPolicy",
    "PolicySample",
    "UpdateMetrics",
    "ValueNet",
    "behaviour_clone",
    "bootstrap_next_values",
    "cpo_step",
    "gae",
    "load_policy",
    "policy_from_bytes",
    "policy_to_bytes",
    "save_policy",
]
