"""Sweep files: validation before anything starts (keys and values named), expansion, the shipped files, --dry-run."""

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from service.cli.main import main
from service.config import ConfigError, load_config, parse_value
from service.sweep.spec import SWEEP_DIR, expand, load_sweep, parse_sweep, resolved_sweep_yaml, set_text


def _spec(**fields):
    return parse_sweep({"name": "t", "base": "smoke", **fields})


def test_unknown_sweep_key_is_named():
    with pytest.raises(ConfigError, match=r"unknown key 'grdi' \(allowed: name, description, base, set, grid"):
        _spec(grdi=[])


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"seeds": [1, 1]}, r"seeds = \[1, 1\]: seeds must be distinct"),
        ({"seeds": []}, r"seeds = \[\]"),
        ({"eval_episodes": 0}, r"eval_episodes = 0: Input should be greater than or equal to 1"),
        ({"learner_cpus": -1.0}, r"learner_cpus = -1.0"),
        ({"max_failures": "two"}, r"max_failures = 'two'"),
    ],
)
def test_bad_sweep_values_are_named(fields, message):
    with pytest.raises(ConfigError, match=message):
        _spec(**fields)


def test_unknown_config_key_in_the_grid_names_the_trial_and_the_key():
    spec = _spec(grid=[{"learner.algorithm": ["cpo", "trpo"]}, {"learner.algo": [1]}])
    with pytest.raises(ConfigError, match=r"trial algorithm=cpo,algo=1,seed=123: .*unknown key 'learner.algo'"):
        expand(spec)


def test_bad_config_value_in_the_grid_is_named():
    spec = _spec(grid=[{"constraint.radius": [0.05, -0.1]}], seeds=[7])
    with pytest.raises(ConfigError, match=r"trial r=-0.1,seed=7: .*constraint.radius = -0.1: Input should be greater"):
        expand(spec)


def test_bad_value_in_the_command_lines_set_is_named():
    with pytest.raises(ConfigError, match=r"rollout.num_workers = 0"):
        expand(_spec(), ["rollout.num_workers=0"])


@pytest.mark.parametrize(
    ("fields", "overrides", "message"),
    [
        ({"grid": [{"a.b": [1, 2], "c.d": [1]}]}, (), r"equal, non-empty lists: \{'a.b': 2, 'c.d': 1\}"),
        ({"grid": [{"seed": [1, 2]}]}, (), r"grid key 'seed' cannot vary"),
        ({"grid": [{"iterations": [1]}, {"iterations": [2]}]}, (), r"'iterations' is in more than one axis"),
        ({"grid": [["iterations=1", "checkpoint_every=2"]]}, (), r"every point must set the same keys"),
        ({"grid": [["iterations"]]}, (), r"'iterations' must look like key=value"),
        ({"grid": [{"iterations": [1, 2]}]}, ["iterations=3"], r"--set iterations: the grid varies iterations"),
        ({}, ["seed=3"], r"--set seed is not allowed in a sweep: use --seeds"),
        ({"set": ["name=x"]}, (), r"--set name is not allowed"),
        ({"grid": [{"preset": ["cpo", "nope"]}]}, (), r"trial nope,seed=123: unknown preset 'nope'"),
    ],
)
def test_grid_mistakes_are_refused(fields, overrides, message):
    with pytest.raises(ConfigError, match=message):
        expand(_spec(**fields), overrides)


def test_axes_multiply_and_an_axis_keys_vary_together():
    spec = _spec(
        grid=[
            {"preset": ["smoke", "quickstart"]},
            {"constraint.penalty": [10, 0.1], "learner.cost_limit": [250, 2.5]},
        ],
        seeds=[5, 6],
    )
    trials = expand(spec, ["rollout.num_workers=1"])
    assert len(trials) == 2 * 2 * 2
    seen = {(t.preset, t.config.constraint.penalty, t.config.learner.cost_limit, t.seed) for t in trials}
    assert seen == {(p, c, cl, s) for p in ("smoke", "quickstart") for c, cl in ((10, 250), (0.1, 2.5)) for s in (5, 6)}
    first = trials[0]
    assert first.id == "smoke,c=10,cl=250,seed=5" and first.config.name == first.id and first.config.seed == 5
    assert first.settings == "preset=smoke constraint.penalty=10 learner.cost_limit=250"
    assert all(t.config.rollout.num_workers == 1 for t in trials)
    # the quickstart preset's own values survive where nothing overrides them
    assert {t.config.iterations for t in trials if t.preset == "quickstart"} == {load_config("quickstart").iterations}


def test_points_in_set_syntax_equal_the_mapping_form():
    as_points = _spec(
        grid=[["constraint.penalty=10 learner.cost_limit=250", ["constraint.penalty=0.1", "learner.cost_limit=2.5"]]]
    )
    as_mapping = _spec(grid=[{"constraint.penalty": [10, 0.1], "learner.cost_limit": [250, 2.5]}])
    assert [t.config for t in expand(as_points)] == [t.config for t in expand(as_mapping)]


@given(st.one_of(st.integers(), st.floats(allow_nan=False, allow_infinity=False), st.booleans(), st.none()))
def test_set_text_reads_back_as_the_same_value(value):
    assert parse_value(set_text(value)) == value


PAPER = {"exp1": 27, "exp2": 9, "exp3": 3, "exp4": 2, "shield": 27}
#: Experiments 3 and 4 run on seed 123 as the paper ran them (issue 34); the others on three seeds.
SEEDS = {"exp3": [123], "exp4": [123]}


@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_sweeps_have_the_papers_settings(name):
    trials = expand(load_sweep(name), source=name)
    assert len(trials) == PAPER[name]
    for t in trials:
        c = t.config
        assert c.iterations == (0 if t.preset == "shield_only" else 200)
        assert (c.rollout.episodes_per_iteration, c.env.horizon) == (200, 200)
        assert (c.constraint.t_min, c.constraint.t_max) == (-0.1, 1.1)
        assert c.constraint.axial == "normalized"  # Eq. 1; the authors' count comes from the evaluation
    assert sorted({t.seed for t in trials}) == SEEDS.get(name, [1, 2, 123])
    assert load_sweep(name).eval_episodes == 500


def test_experiment_grids():
    def values(name, *fields):
        return sorted({tuple(f(t.config) for f in fields) for t in expand(load_sweep(name))})

    radius = lambda c: c.constraint.radius  # noqa: E731
    algo = lambda c: (c.learner.algorithm, c.shield.enabled, c.iterations)  # noqa: E731
    pair = lambda c: (c.constraint.penalty, c.learner.cost_limit)  # noqa: E731
    assert values("exp1", algo, radius, pair) == sorted(
        ((a, False, 200), r, (0.01, 0.25)) for a in ("cpo", "trpo", "trpo_rp") for r in (0.1, 0.05, 0.03)
    )
    assert values("exp2", radius, pair) == [(0.03, (0.01, 0.25)), (0.05, (0.01, 0.25)), (0.15, (0.01, 0.25))]
    assert values("exp3", radius, pair) == [(0.05, (0.01, cl)) for cl in (0.1, 0.25, 0.5)]
    # (0.01, 0.25) is exp3's cl = 0.25 trial
    assert values("exp4", radius, pair) == [(0.05, p) for p in ((0.1, 2.5), (10, 250))]
    assert values("shield", algo, radius) == sorted(
        (a, r) for a in (("trpo", True, 200), ("cpo", True, 200), ("cpo", True, 0)) for r in (0.1, 0.05, 0.03)
    )


def test_every_shipped_sweep_file_is_valid():
    files = sorted(SWEEP_DIR.glob("*.yaml"))
    assert {p.stem for p in files} == {
        *("exp1", "exp2", "exp3", "exp4", "shield", "ci"),
        *("repro_learners", "repro_shield", "repro_radii", "shield_learner_action", "shield_near"),
        *("binding", "binding_honest", "binding_cpo", "binding_pid", "binding_trpo", "binding_lag", "shield_brake"),
        *("binding_mixed", "binding_margin"),
    }
    for path in files:
        assert expand(load_sweep(path))


def test_the_reproductions_shield_sweep_is_repro_shield_trained_on_the_proposed_action():
    proposed = expand(load_sweep("shield_learner_action"))
    executed = {t.id: t.config for t in expand(load_sweep("repro_shield"))}
    assert len(proposed) == len(executed) == 6
    for t in proposed:
        assert t.config.shield.learner_action == "proposed"
        twin = executed[t.id]
        assert twin.shield.learner_action == "executed"
        shield = twin.shield.model_copy(update={"learner_action": "proposed"})
        assert t.config == twin.model_copy(update={"shield": shield})


def test_the_near_horizon_sweep_differs_from_the_learner_action_sweep_in_the_horizons_alone():
    near = expand(load_sweep("shield_near"))
    far = {t.id: t.config for t in expand(load_sweep("shield_learner_action"))}
    assert len(near) == len(far) == 6
    for t in near:
        assert (t.config.shield.horizons, t.config.shield.hard_horizons) == ((1, 2, 3), 0)
        twin = far[t.id]
        assert (twin.shield.horizons, twin.shield.hard_horizons) == ((1, 2, 3, 6, 9), 3)
        shield = twin.shield.model_copy(update={"horizons": (1, 2, 3), "hard_horizons": 0})
        assert t.config == twin.model_copy(update={"shield": shield})


def test_the_reproductions_trials_are_the_experiments_trials():
    """The reproduction's sweeps run a subset of exp1 and shield, in an order that finishes the headline first:
    each of their trials has the same run config (all but its name) as one of the experiments'."""

    def learned(trial):  # type: ignore[no-untyped-def]
        return trial.config.model_dump(mode="json", exclude={"name"})

    experiments = [learned(t) for name in ("exp1", "shield") for t in expand(load_sweep(SWEEP_DIR / f"{name}.yaml"))]
    repro = [t for name in ("repro_learners", "shield_learner_action", "repro_radii")
             for t in expand(load_sweep(SWEEP_DIR / f"{name}.yaml"))]  # fmt: skip
    assert len(repro) == 9 + 6 + 6
    for trial in repro:
        assert learned(trial) in experiments, trial.id
    assert len({t.id for t in repro}) == len(repro)


def test_the_binding_sweeps_are_the_trials_issue_34_asks_for():
    """CPO and TRPO-PID at (r, cl) = (0.03, 0.05) and (0.05, 0.02) on seeds 123, 1, 2; TRPO-Lagrangian at r = 0.03
    on seed 123; TRPO at r = 0.03 on seeds 1, 2 (seed 123's is the reproduction's); the paper's settings."""
    got = set()
    for name in ("binding", "binding_pid", "binding_trpo", "binding_lag"):
        for t in expand(load_sweep(name)):
            c = t.config
            assert (c.iterations, c.rollout.episodes_per_iteration, c.env.horizon) == (200, 200, 200)
            assert (c.constraint.t_min, c.constraint.t_max, c.constraint.penalty) == (-0.1, 1.1, 0.01)
            assert not c.shield.enabled
            got.add((c.learner.algorithm, c.constraint.radius, c.learner.cost_limit, t.seed))
            if c.learner.algorithm == "cpo":  # the paper's CPO (cpo_honest, dexsafe's cost step, collapsed)
                assert (c.learner.cost_gae_lambda, c.learner.cost_gradient_folds) == (0.97, 0)
            elif c.learner.algorithm in ("trpo_pid", "trpo_lag"):  # as probed; at cost GAE 0.5 trpo_pid collapsed
                assert (c.learner.cost_gae_lambda, c.learner.cost_limit_margin) == (0.97, 0.2)
    limits = ((0.03, 0.05), (0.05, 0.02))
    want = {(a, r, cl, s) for a in ("cpo", "trpo_pid") for r, cl in limits for s in (123, 1, 2)}
    want |= {("trpo_lag", 0.03, 0.05, 123), ("trpo", 0.03, 0.05, 1), ("trpo", 0.03, 0.05, 2)}
    assert got == want


def test_binding_honest_is_the_honest_cost_step_at_cost_gae_097_on_the_binding_limits():
    """cpo_honest (4 folds, 20 % margin, the guard) with the paper's cost GAE 0.97, at both binding limits on three
    seeds, with binding's settings otherwise: the same trials as binding's CPO but for the cost step."""
    honest = expand(load_sweep("binding_honest"))
    binding = expand(load_sweep("binding"))
    paper = {(t.config.constraint.radius, t.seed): t.config for t in binding if t.config.learner.algorithm == "cpo"}
    assert len(honest) == 2 and {t.seed for t in honest} == {123}  # binding_cpo's ablation
    for t in honest:
        c = t.config.learner
        assert c.algorithm == "cpo"
        assert (c.cost_gae_lambda, c.cost_gradient_folds, c.cost_limit_margin) == (0.97, 4, 0.2)
        twin = paper[(t.config.constraint.radius, t.seed)]
        assert twin.learner.cost_gae_lambda == 0.97 and twin.learner.cost_gradient_folds == 0  # the paper's CPO
        assert (c.cost_limit, t.config.env) == (twin.learner.cost_limit, twin.env)
        assert t.config.constraint == twin.constraint and t.config.iterations == twin.iterations == 200


def test_binding_margin_is_binding_mixed_aiming_30_per_cent_below_the_limit():
    """binding_margin's trials are binding_mixed's, seed for seed and limit for limit, but for the margin: 0.3."""
    margin = expand(load_sweep("binding_margin"))
    mixed = expand(load_sweep("binding_mixed"))
    assert [t.id.replace("cpo_margin", "cpo_mixed") for t in margin] == [t.id for t in mixed]
    for t, twin in zip(margin, mixed, strict=True):
        assert (t.config.learner.cost_limit_margin, twin.config.learner.cost_limit_margin) == (0.3, 0.2)
        learner = t.config.learner.model_copy(update={"cost_limit_margin": 0.2})
        assert t.config.model_copy(update={"name": twin.config.name, "learner": learner}) == twin.config


def test_binding_mixed_is_binding_cpo_with_a_recovery_that_also_learns():
    """binding_mixed's trials are binding_cpo's, seed for seed and limit for limit, but for the recovery: 0.8 of the
    pure cost step's fall within KL 0.0625, and the shield's recovery setting, which does not act with it off."""
    mixed = expand(load_sweep("binding_mixed"))
    pure = expand(load_sweep("binding_cpo"))
    assert [t.id.replace("cpo_mixed", "cpo_binding") for t in mixed] == [t.id for t in pure]
    for t, twin in zip(mixed, pure, strict=True):
        c = t.config
        assert (c.learner.recovery_cost_fraction, c.learner.recovery_kl_delta) == (0.8, 0.0625)
        assert (twin.config.learner.recovery_cost_fraction, twin.config.learner.recovery_kl_delta) == (1.0, 0.04)
        assert not c.shield.enabled
        learner = c.learner.model_copy(update={"recovery_cost_fraction": 1.0, "recovery_kl_delta": 0.04})
        assert c.model_copy(update={"name": twin.config.name, "learner": learner, "shield": twin.config.shield}) == (
            twin.config
        )


def test_binding_cpo_is_binding_honest_with_a_wider_recovery_step_on_three_seeds():
    """CPO's binding sweep: binding_honest's trials but for the recovery trust region (0.04, not kl_delta), on
    seeds 123, 1, 2, with the same ids' order (seed by seed)."""
    wide = expand(load_sweep("binding_cpo"))
    honest = {(t.config.constraint.radius, t.seed): t.config for t in expand(load_sweep("binding_honest"))}
    assert [(t.config.constraint.radius, t.config.learner.cost_limit, t.seed) for t in wide] == [
        (r, cl, s) for s in (123, 1, 2) for r, cl in ((0.03, 0.05), (0.05, 0.02))
    ]
    for t in wide:
        c = t.config
        assert c.learner.recovery_kl_delta == 0.04 and c.learner.kl_delta == 0.01
        twin = honest.get((c.constraint.radius, t.seed))
        if twin is not None:  # seed 123: everything else equal
            assert twin.learner.recovery_kl_delta is None
            assert c.model_copy(update={"name": twin.name, "learner": twin.learner}) == twin
            assert c.learner.model_copy(update={"recovery_kl_delta": None}) == twin.learner


def test_trials_run_seed_by_seed():
    spec = _spec(grid=[{"learner.algorithm": ["cpo", "trpo"]}], seeds=[7, 3])
    assert [t.id for t in expand(spec)] == [
        "algorithm=cpo,seed=7", "algorithm=trpo,seed=7", "algorithm=cpo,seed=3", "algorithm=trpo,seed=3",
    ]  # fmt: skip


DRY_RUN_CI = """\
sweep ci: 2 trials into {out} (CPO and TRPO at the smoke preset's scale, 3 iterations each)
  trial                    settings                 seed  iterations  episodes/it  steps/ep  CPUs
  algorithm=cpo,seed=123   learner.algorithm=cpo     123           3            8        20     2
  algorithm=trpo,seed=123  learner.algorithm=trpo    123           3            8        20     2
total: 6 iterations, 48 training episodes (960 steps); 16 evaluation episodes (8 per trial); each trial retried up \
to 2 times
"""


def test_dry_run_prints_the_trials_and_starts_nothing(tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["sweep", "ci", "--dry-run", "--out", str(out)]) == 0
    assert capsys.readouterr().out == DRY_RUN_CI.format(out=out)
    assert not out.exists()
    # --seeds changes the trials; 3 iterations x 8 episodes x 20 steps = 480 steps each
    assert main(["sweep", "ci", "--dry-run", "--seeds", "4,5", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "4 trials" in text and "algorithm=trpo,seed=5 " in text and "(1,920 steps)" in text
    # shield_brake: 6 shielded trials x 500 episodes with the shield on, off, and on each of its six other
    # evaluations (p = 0.2, a delay of one step, both; each with the shield on and off): 6 x 500 x 8 = 24,000
    assert main(["sweep", "shield_brake", "--dry-run", "--out", str(out)]) == 0
    assert "24,000 evaluation episodes" in capsys.readouterr().out


def test_sweep_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["sweep", "nope"]) == 2
    assert main(["sweep", "ci", "--set", "learner.algorithm=trpo"]) == 2
    assert main(["sweep", "ci", "--seeds", "1,x"]) == 2
    assert main(["sweep", "--resume", str(tmp_path)]) == 2
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 5 and all(line.startswith("dexsafe: ") for line in err)
    assert "sweep file 'nope' does not exist" in err[0]
    assert "the grid varies learner.algorithm" in err[1]
    assert "--seeds must be comma-separated integers" in err[2]
    assert "is not a sweep directory" in err[3] and "is not a sweep directory" in err[4]


def test_resume_with_more_seeds_adds_their_trials_and_keeps_the_rest(tmp_path, capsys, monkeypatch):
    import service.sweep.tune as tune

    sweep_dir = tmp_path / "ci"
    sweep_dir.mkdir()
    (sweep_dir / "sweep.yaml").write_text(resolved_sweep_yaml(load_sweep("ci"), [], None))
    stored = (sweep_dir / "sweep.yaml").read_text()
    # --dry-run shows the trials the added seed brings and changes nothing
    assert main(["sweep", "--resume", str(sweep_dir), "--seeds", "123,7", "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "4 trials" in text and "algorithm=trpo,seed=7 " in text and "algorithm=cpo,seed=123 " in text
    assert (sweep_dir / "sweep.yaml").read_text() == stored
    # a seed the sweep has cannot be dropped, nor a bad one added
    assert main(["sweep", "--resume", str(sweep_dir), "--seeds", "7"]) == 2
    assert main(["sweep", "--resume", str(sweep_dir), "--seeds", "123,-1"]) == 2
    assert main(["sweep", "--resume", str(sweep_dir), "--seeds", "123", "--set", "iterations=2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "must keep the sweep's seeds [123] (missing: 123)" in err[0]
    assert "seeds must be >= 0" in err[1] and "give no FILE, --set or --out" in err[2]
    # run: the stored sweep gains the seed (the sweep's own first), and a later plain --resume keeps it
    ran = []
    monkeypatch.setattr(tune, "run_sweep", lambda spec, trials, *a, **k: ran.append([t.id for t in trials]) or [])
    assert main(["sweep", "--resume", str(sweep_dir), "--seeds", "7,123"]) == 0
    assert "seeds 7 added to ci" in capsys.readouterr().out
    ids = ["algorithm=cpo,seed=123", "algorithm=trpo,seed=123", "algorithm=cpo,seed=7", "algorithm=trpo,seed=7"]
    assert ran == [ids]
    assert load_sweep(sweep_dir / "sweep.yaml").seeds == [123, 7]
    assert main(["sweep", "--resume", str(sweep_dir)]) == 0 and ran[-1] == ids


PLANT = {"plant_p0.2": ["env.plant_scale=0.2"]}


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"as_trained": ["env.plant_scale=0.2"]}, r"'as_trained' is the name of an evaluation every trial makes"),
        ({"shield_off": ["shield.enabled=false"]}, r"'shield_off' is the name of an evaluation every trial makes"),
        ({"p 0.2": ["env.plant_scale=0.2"]}, r"'p 0.2': a name is a letter, then letters, digits"),
        ({"0.2": ["env.plant_scale=0.2"]}, r"'0.2': a name is a letter"),
        ({"plant": []}, r"plant: give at least one key=value"),
    ],
)
def test_extra_evaluation_names_are_checked_when_the_file_loads(extra, message):
    with pytest.raises(ConfigError, match=r"invalid sweep: extra_evals = .*" + message):
        _spec(extra_evals=extra)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["env.plant_scal=0.2"], r"invalid configuration: unknown key 'env.plant_scal'"),
        (["env.plant_scale=1.5"], r"invalid configuration: env.plant_scale = 1.5: Input should"),
        (["env.plant_scale"], r"'env.plant_scale' must look like key=value"),
        (["learner.algorithm=trpo"], r"learner.algorithm cannot change in an evaluation"),
        (["seed=5"], r"seed cannot change in an evaluation"),
        # smoke's 2 workers of 1 CPU: the trial's placement group holds no third
        (["rollout.num_workers=3"], r"3 rollout workers x 1 CPU do not fit in trial seed=123's 2 x 1"),
        (["rollout.worker_cpus=2"], r"2 rollout workers x 2 CPU do not fit"),
    ],
)
def test_bad_extra_evaluation_overrides_name_the_evaluation(overrides, message):
    with pytest.raises(ConfigError, match=r"<sweep>: extra_evals.plant: " + message):
        expand(_spec(extra_evals={"plant": overrides}))


def test_extra_evaluations_are_kept_in_the_resolved_sweep_and_absent_in_an_old_one():
    tree = yaml.safe_load(resolved_sweep_yaml(_spec(), [], None))
    assert tree.pop("extra_evals") == {}
    old = parse_sweep(tree)  # a sweep.yaml written before the field (--resume reads it): nothing more to evaluate
    assert old.extra_evals == {} and expand(old)
    evals = {**PLANT, "off": ["env.plant_scale=0.2", "shield.enabled=false"]}
    spec = _spec(extra_evals=evals, grid=[{"rollout.num_workers": [1, 2]}])
    again = parse_sweep(yaml.safe_load(resolved_sweep_yaml(spec, [], None)))
    assert again.extra_evals == evals and list(again.extra_evals) == ["plant_p0.2", "off"]  # in the file's order
    assert [t.config for t in expand(again)] == [t.config for t in expand(_spec(grid=spec.grid))]


def test_fewer_rollout_workers_fit_in_every_trial():
    spec = _spec(grid=[{"rollout.num_workers": [1, 2]}], extra_evals={"one": ["rollout.num_workers=1"]})
    assert len(expand(spec)) == 6  # 2 points x the default seeds 123, 1, 2
    with pytest.raises(ConfigError, match=r"extra_evals.two: 2 rollout workers x 1 CPU do not fit in trial "):
        expand(spec.model_copy(update={"extra_evals": {"two": ["rollout.num_workers=2"]}}))


def test_the_braking_shield_sweep_evaluates_on_perturbed_plants_and_late_commands_shield_on_and_off():
    spec = load_sweep("shield_brake")
    assert spec.extra_evals == {
        "plant_p0.2": ["env.plant_scale=0.2"],
        "plant_p0.2_shield_off": ["env.plant_scale=0.2", "shield.enabled=false"],
        "delay1": ["env.plant_delay=1"],
        "delay1_shield_off": ["env.plant_delay=1", "shield.enabled=false"],
        "plant_p0.2_delay1": ["env.plant_scale=0.2", "env.plant_delay=1"],
        "plant_p0.2_delay1_shield_off": ["env.plant_scale=0.2", "env.plant_delay=1", "shield.enabled=false"],
    }
    trials = expand(spec)
    # the same six trials as before the field (their ids name their run directories)
    assert [t.id for t in trials] == [f"{p},seed={s}" for s in (123, 1, 2) for p in ("trpo_shield", "cpo_shield")]
    for t in trials:
        assert t.config.env.plant_scale == 0.0 and t.config.shield.enabled
        assert t.config.shield.relinearize_recovery == "never"  # the leak's fix (docs/shield.md)
