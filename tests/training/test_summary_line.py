"""The per-iteration line `dexsafe train` prints: the cost beside its limit is the one the learner is bound by."""

from service.config import load_config
from service.training.driver import _summary

ROW = {
    "samples": 20000,
    "rollout/success_rate": 62.0,
    "rollout/violations_per_episode": 7.7,
    "rollout/cost_per_episode": 0.077,
    "cpo/j_c": 0.279,
    "time/iteration": 12.34,
}


def test_the_line_shows_eq1_cost_by_default():
    line = _summary(ROW, load_config(None, ["learner.cost_limit=0.05"]))
    assert line == "samples 20,000 | success 62% | viol/ep 7.7 | cost 0.077/0.05 | 12.3 s/it"


def test_on_the_intervention_cost_the_line_shows_that_cost_and_the_shield_rate():
    config = load_config(None, ["shield.enabled=true", "shield.learner_cost=intervention", "learner.cost_limit=0.2"])
    line = _summary(ROW | {"shield/intervention_rate": 0.518}, config)
    assert line == (
        "samples 20,000 | success 62% | viol/ep 7.7 | interventions' cost 0.279/0.2 | shield 52% | 12.3 s/it"
    )
