"""A setting added later: an old run's config.yaml reads as the value it ran with, and its checkpoints still match."""

import shutil
from pathlib import Path

from service.config import load_config
from service.training import runs
from service.training.driver import _config_digest_for_resume

DATA = Path(__file__).parent / "data"

# Written into ckpt_000110 of the reproduction's trpo_shield seed-123 trial by commit 9012a3e, before
# shield.learner_action existed; the config is that trial's config.yaml, copied here unchanged.
OLD_DIGEST = "8f2e39e2d66c67cf"


def _old_config(tmp_path):
    shutil.copy(DATA / "trpo_shield_seed123_config.yaml", tmp_path / runs.CONFIG_FILE)
    return runs.read_config(tmp_path)


def test_a_run_written_before_learner_action_existed_reads_as_executed_and_still_matches(tmp_path):
    assert "learner_action" not in (DATA / "trpo_shield_seed123_config.yaml").read_text()
    config = _old_config(tmp_path)
    assert config.shield.enabled and config.shield.learner_action == "executed"
    assert _config_digest_for_resume(config) == OLD_DIGEST


def test_learning_from_the_proposed_action_is_a_different_run(tmp_path):
    config = _old_config(tmp_path)
    proposed = config.model_copy(update={"shield": config.shield.model_copy(update={"learner_action": "proposed"})})
    assert _config_digest_for_resume(proposed) != OLD_DIGEST


def test_new_shielded_runs_train_on_the_proposed_action_unless_told():
    assert load_config("trpo_shield").shield.learner_action == "proposed"
    assert load_config("trpo_shield", ["shield.learner_action=executed"]).shield.learner_action == "executed"
