"""A setting added later: an old run's config.yaml reads as the value it ran with, and its checkpoints still match."""

import shutil
from pathlib import Path

from service.config import load_config
from service.training import runs
from service.training.driver import _config_digest_for_resume, _digest_matches

DATA = Path(__file__).parent / "data"

# Written into ckpt_000110 of the reproduction's trpo_shield seed-123 trial by commit 9012a3e, before
# shield.learner_action existed; the config is that trial's config.yaml, copied here unchanged.
OLD_DIGEST = "8f2e39e2d66c67cf"
# Unshielded: ckpt_000000 of the reproduction's cpo seed-2 trial, written before shield.learner_action existed,
# and of its trpo seed-2 trial, written at 2d9e539 with learner_action: proposed kept in the digest.
CPO_SEED2_DIGEST = "a31311dd84d1fb57"
TRPO_SEED2_DIGEST = "445d3690e905962a"


def _old_config(tmp_path, name="trpo_shield_seed123_config.yaml"):
    shutil.copy(DATA / name, tmp_path / runs.CONFIG_FILE)
    return runs.read_config(tmp_path)


def _learning_from(config, action):
    return config.model_copy(update={"shield": config.shield.model_copy(update={"learner_action": action})})


def test_a_run_written_before_learner_action_existed_reads_as_executed_and_still_matches(tmp_path):
    assert "learner_action" not in (DATA / "trpo_shield_seed123_config.yaml").read_text()
    config = _old_config(tmp_path)
    assert config.shield.enabled and config.shield.learner_action == "executed"
    assert _config_digest_for_resume(config, name_kept=True) == OLD_DIGEST
    assert _digest_matches(OLD_DIGEST, config)


def test_learning_from_the_proposed_action_is_a_different_run(tmp_path):
    config = _old_config(tmp_path)
    assert _config_digest_for_resume(_learning_from(config, "proposed"), name_kept=True) != OLD_DIGEST
    assert not _digest_matches(OLD_DIGEST, _learning_from(config, "proposed"))


def test_an_unshielded_run_from_before_the_default_changed_resumes_under_the_new_default(tmp_path):
    # A sweep resumed today builds the trial's config from its preset, where the default is now proposed; with the
    # shield off the setting does nothing, so the run is the same one.
    config = _old_config(tmp_path, "cpo_seed2_config.yaml")
    assert not config.shield.enabled and config.shield.learner_action == "executed"
    for action in ("executed", "proposed"):
        assert _config_digest_for_resume(_learning_from(config, action), name_kept=True) == CPO_SEED2_DIGEST
        assert _digest_matches(CPO_SEED2_DIGEST, _learning_from(config, action))


def test_an_unshielded_checkpoint_that_kept_the_inert_setting_still_resumes(tmp_path):
    config = _old_config(tmp_path, "trpo_seed2_config.yaml")
    assert config.shield.learner_action == "proposed"
    assert _config_digest_for_resume(config, inert_kept=True, name_kept=True) == TRPO_SEED2_DIGEST
    assert _config_digest_for_resume(config, name_kept=True) != TRPO_SEED2_DIGEST  # the rule since leaves it out
    assert _digest_matches(TRPO_SEED2_DIGEST, config)
    # but the digest still sees what the run learns
    assert not _digest_matches(TRPO_SEED2_DIGEST, config.model_copy(update={"seed": 3}))


def test_a_renamed_run_is_the_same_run_but_a_changed_one_is_not(tmp_path):
    # A probe that becomes a sweep's trial keeps its checkpoints: the name is not what the run learns.
    config = _old_config(tmp_path, "cpo_seed2_config.yaml")
    today = _config_digest_for_resume(config)
    assert today != CPO_SEED2_DIGEST  # written without the name
    renamed = config.model_copy(update={"name": "cpo,r=0.05,seed=2"})
    assert _config_digest_for_resume(renamed) == today and _digest_matches(today, renamed)
    learner = config.learner.model_copy(update={"cost_gae_lambda": 0.5})
    assert not _digest_matches(today, renamed.model_copy(update={"learner": learner}))
    # A checkpoint written while the name was in the digest resumes under its own name only.
    assert not _digest_matches(CPO_SEED2_DIGEST, renamed)


def test_new_shielded_runs_train_on_the_proposed_action_unless_told():
    assert load_config("trpo_shield").shield.learner_action == "proposed"
    assert load_config("trpo_shield", ["shield.learner_action=executed"]).shield.learner_action == "executed"


def test_every_setting_added_since_the_oldest_runs_is_declared_with_the_value_they_ran_with():
    """A new config field missing from ADDED_LATER would enter the digest of every older run and refuse its resume
    (the published checkpoints among them): each field an old trial's config.yaml lacks must be declared."""
    from service.config import RunConfig

    old = runs.load_yaml(DATA / "cpo_seed2_config.yaml")
    declared = {(section, key) for section, key, _ in runs.ADDED_LATER}
    for section, values in RunConfig().model_dump(mode="json").items():
        if isinstance(values, dict):
            missing = {(section, key) for key in values if key not in old.get(section, {})} - declared
            assert not missing, (
                f"declare in service.training.runs.ADDED_LATER, with the value older runs implied: {missing}"
            )


def _recovering(config, relinearize, enabled):
    shield = config.shield.model_copy(update={"relinearize_recovery": relinearize, "enabled": enabled})
    return config.model_copy(update={"shield": shield})


def test_an_unshielded_run_resumes_whatever_the_shield_would_do_on_a_recovery(tmp_path):
    """binding_cpo's trials were written with relinearize_recovery: always (then the default), binding_mixed's are
    built with never (the default since): with the shield off both are one run. A checkpoint that wrote never into
    its digest (the rule until 2026-12-25) resumes too; with the shield on the setting still splits runs."""
    config = _old_config(tmp_path, "cpo_seed2_config.yaml")
    assert not config.shield.enabled
    written_always = _config_digest_for_resume(_recovering(config, "always", False))
    written_never = _config_digest_for_resume(
        _recovering(config, "never", False), inert_rules=runs.ACTS_ONLY_WITH_UNTIL_2026_12_25
    )
    assert written_never != written_always  # the older rule kept it
    for value in ("always", "never", "best"):
        assert _digest_matches(written_always, _recovering(config, value, False))
    assert _digest_matches(written_never, _recovering(config, "never", False))
    shielded = _config_digest_for_resume(_recovering(config, "always", True))
    assert not _digest_matches(shielded, _recovering(config, "never", True))
    assert _digest_matches(shielded, _recovering(config, "always", True))
