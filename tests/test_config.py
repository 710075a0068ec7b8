"""Every invalid configuration is refused before any work starts, with the key, the value and what is allowed."""

from pathlib import Path

import pytest

from service.cli.main import main
from service.config import CONFIG_DIR, ConfigError, RunConfig, load_config, preset_names


def test_defaults_are_the_papers():
    c = RunConfig()
    assert (c.constraint.radius, c.constraint.t_min, c.constraint.t_max, c.constraint.penalty) == (
        0.05,
        -0.1,
        1.1,
        0.01,
    )
    assert (c.constraint.axial, c.constraint.far_end, c.constraint.active) == (
        "normalized",
        "initial_ball",
        "until_lift",
    )
    assert (c.learner.gamma, c.learner.gae_lambda, c.learner.kl_delta, c.learner.cost_limit) == (
        0.995,
        0.97,
        0.01,
        0.25,
    )
    assert c.rollout.episodes_per_iteration == 200 and c.env.horizon == 200


def test_override_parses_yaml_values():
    c = load_config(None, ["constraint.radius=0.03", "learner.algorithm=trpo", "learner.cg_damping=1e-3"])
    assert c.constraint.radius == 0.03
    assert c.learner.algorithm == "trpo"
    assert c.learner.cg_damping == 1e-3  # `1e-3` is a float here, not YAML 1.1's string


@pytest.mark.parametrize(
    ("override", "fragments"),
    [
        ("constraint.radius=0", ["constraint.radius", "0", "greater than 0"]),
        ("constraint.radius=-0.01", ["constraint.radius", "-0.01", "greater than 0"]),
        ("constraint.t_min=1.2", ["t_min must be < t_max", "1.2", "1.1"]),
        ("constraint.penalty=-1", ["constraint.penalty", "-1", "greater than or equal to 0"]),
        ("learner.cost_limit=-0.5", ["learner.cost_limit", "-0.5", "greater than or equal to 0"]),
        ("learner.algorithm=ppo", ["learner.algorithm", "'ppo'", "'cpo', 'trpo', 'trpo_rp', 'trpo_lag' or 'trpo_pid'"]),
        ("constraint.radus=0.03", ["unknown key 'constraint.radus'", "radius"]),
        ("learnr.algorithm=cpo", ["unknown key 'learnr'", "learner"]),
        ("constraint.radius=abc", ["constraint.radius", "'abc'", "valid number"]),
        ("shield.enabled=1", ["shield.enabled", "valid boolean"]),
        ("rollout.num_workers=1.5", ["rollout.num_workers", "1.5", "valid integer"]),
        ("constraint.axial=meters", ["constraint.axial", "'normalized' or 'metres'"]),
    ],
)
def test_invalid_values_are_refused_with_key_value_and_allowed(override, fragments):
    with pytest.raises(ConfigError) as e:
        load_config(None, [override])
    for fragment in fragments:
        assert fragment in str(e.value)


def test_t_min_equal_t_max_refused():
    with pytest.raises(ConfigError, match="t_min must be < t_max"):
        load_config(None, ["constraint.t_min=0.5", "constraint.t_max=0.5"])


def test_malformed_override_and_unknown_preset():
    with pytest.raises(ConfigError, match="key=value"):
        load_config(None, ["constraint.radius"])
    with pytest.raises(ConfigError, match="unknown preset"):
        load_config("no_such_preset")


def test_unknown_key_in_yaml_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("constraint:\n  radious: 0.03\n")
    with pytest.raises(ConfigError, match="radious"):
        load_config(path)


def test_config_is_frozen():
    c = RunConfig()
    with pytest.raises(ValueError):
        c.constraint.radius = 0.1  # type: ignore[misc]


@pytest.mark.parametrize("preset", sorted(p.stem for p in CONFIG_DIR.glob("*.yaml")))
def test_every_preset_validates(preset):
    load_config(preset)


def test_extends_merges_and_overrides():
    c = load_config("trpo")
    assert c.learner.algorithm == "trpo" and c.constraint.radius == 0.05  # from `extends: cpo`


def test_cli_exit_code_and_message(capsys):
    assert main(["config", "--set", "constraint.radius=-1"]) == 2
    err = capsys.readouterr().err
    assert "constraint.radius = -1" in err


def test_presets_come_from_the_installed_package_not_the_working_directory(tmp_path, monkeypatch):
    """The presets are the `configs` package's data (what a wheel ships), found from any directory."""
    from importlib.resources import files

    monkeypatch.chdir(tmp_path)
    assert CONFIG_DIR == Path(str(files("configs")))
    assert load_config("cpo_shield").shield.enabled  # extends: cpo, resolved inside the package too
    assert {"quickstart", "smoke", "cpo"} <= set(preset_names())


def test_config_list_gives_each_preset_with_its_description(capsys):
    assert main(["config", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == preset_names() and len(lines) >= 10
    by_name = {line.split()[0]: line.split(None, 1)[1] for line in lines}
    assert by_name["cpo"].startswith("Experiment 1 of the paper, CPO at the medium radius")
    assert by_name["quickstart"].startswith("The README's main job")
    assert all(by_name[n] for n in by_name)  # every preset opens with its one-line description


def test_train_help_lists_the_presets_and_the_default(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    out = capsys.readouterr().out
    assert "(default: quickstart)" in out
    for name in preset_names():
        assert f"  {name} " in out


def test_every_package_ships_and_presets_in_sub_folders_too():
    """pyproject's package search finds every package under the four top folders (a sub-package left out of a
    wheel is noticed only after an install), and its package-data takes configs/**/*.yaml, so sweeps/ ships."""
    import tomllib

    from setuptools import find_packages

    root = Path(__file__).parents[1]
    pyproject = tomllib.loads((root / "pyproject.toml").read_text())
    found = set(find_packages(str(root), include=pyproject["tool"]["setuptools"]["packages"]["find"]["include"]))
    on_disk = {
        ".".join(init.parent.relative_to(root).parts)
        for top in ("service", "learner", "shield", "configs")
        for init in (root / top).rglob("__init__.py")
    }
    assert on_disk <= found
    assert {"service.bridge", "service.sweep", "learner.algorithms", "configs"} <= found
    assert "**/*.yaml" in pyproject["tool"]["setuptools"]["package-data"]["configs"]
