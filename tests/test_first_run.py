"""What a new user sees on a first run: the one-time shield compile announced, and no Ray token chatter."""

import os
import subprocess
import sys

import pytest

from service.config import load_config


def test_a_pending_compile_is_announced_before_the_workers_start(monkeypatch, capsys):
    from service import shielded
    from service.train import announce_shield_compile

    monkeypatch.setattr(shielded, "compile_pending", lambda: True)
    announce_shield_compile(load_config("cpo_shield"))
    assert "compiling the shield's numba kernels (once" in capsys.readouterr().out
    announce_shield_compile(load_config("cpo"))  # no shield: nothing to compile
    announce_shield_compile(load_config("cpo_shield", ["shield.backend=python"]))  # the Python reference
    assert capsys.readouterr().out == ""
    monkeypatch.setattr(shielded, "compile_pending", lambda: False)
    announce_shield_compile(load_config("cpo_shield"))
    assert capsys.readouterr().out == ""


def test_compile_pending_reads_numbas_cache_index(monkeypatch, tmp_path):
    """Pending when an entry point's cache index is missing (or stale: numba then reads it as empty), not
    pending when both have entries."""
    from service.shielded import COMPILED_ENTRY_POINTS, compile_pending
    from shield import compiled

    files = [getattr(compiled, name)._cache._cache_file for name in COMPILED_ENTRY_POINTS]
    for f in files:
        monkeypatch.setattr(f, "_load_index", lambda: {("sig", "cpu"): "x.1.nbc"})
    assert not compile_pending()
    monkeypatch.undo()
    monkeypatch.setattr(files[-1], "_index_path", str(tmp_path / "missing.nbi"))  # as after a fresh install
    assert compile_pending()


@pytest.mark.mujoco
def test_no_compile_is_announced_once_a_compiled_shield_was_built():
    """Building a compiled shield leaves numba's cache warm (compiled or loaded), so the notice stays away."""
    from service.config import load_config
    from service.rollout import make_envs
    from service.shielded import compile_pending

    for env in make_envs(load_config(None, ["shield.enabled=true"]), 1):
        env.close()
    assert not compile_pending()


@pytest.mark.ray
def test_rays_first_token_is_created_without_a_line_in_the_output(tmp_path):
    """On a machine without ~/.ray/auth_token, Ray would print "Generated new authentication token and saved
    to ..." into the training output; dexsafe lets it create the token silently."""
    home = tmp_path / "home"
    home.mkdir()
    env = {**os.environ, "HOME": str(home)}
    env.pop("RAY_AUTH_TOKEN", None)
    env.pop("RAY_AUTH_TOKEN_PATH", None)
    code = "from service.cluster import ensure_auth_token_quietly; ensure_auth_token_quietly()"
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "" and "Generated new authentication token" not in done.stderr
    tokens = list(home.rglob("*token*"))
    assert tokens, "Ray created no token file under the temporary HOME"
