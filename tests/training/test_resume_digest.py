"""The resume digest (what a run learns) across versions: a setting added later leaves old runs resumable."""

from pathlib import Path

from service.config import build_config, load_yaml
from service.training.driver import _config_digest_for_resume

DATA = Path(__file__).parent / "data"

# Written into ckpt_000110 of the reproduction's trpo_shield seed-123 trial by commit 9012a3e, before
# shield.learner_action existed; the config is that trial's config.yaml, copied here unchanged.
OLD_DIGEST = "8f2e39e2d66c67cf"


def _config():
    return build_config(load_yaml(DATA / "trpo_shield_seed123_config.yaml"))


def test_a_run_checkpointed_before_learner_action_existed_still_matches():
    config = _config()
    assert config.shield.enabled and config.shield.learner_action == "executed"
    assert _config_digest_for_resume(config) == OLD_DIGEST


def test_learning_from_the_proposed_action_is_a_different_run():
    config = _config()
    proposed = config.model_copy(update={"shield": config.shield.model_copy(update={"learner_action": "proposed"})})
    assert _config_digest_for_resume(proposed) != OLD_DIGEST
