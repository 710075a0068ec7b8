"""A new user's first run: no Ray token chatter (the compile notice: tests/shield/test_compile_notice.py)."""

import os
import subprocess
import sys


def test_rays_first_token_is_created_without_a_line_in_the_output(tmp_path):
    """On a machine without ~/.ray/auth_token, Ray would print "Generated new authentication token and saved
    to ..." into the training output; dexsafe lets it create the token silently."""
    home = tmp_path / "home"
    home.mkdir()
    env = {**os.environ, "HOME": str(home)}
    env.pop("RAY_AUTH_TOKEN", None)
    env.pop("RAY_AUTH_TOKEN_PATH", None)
    code = "from service.rollout.cluster import ensure_auth_token_quietly; ensure_auth_token_quietly()"
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout == "" and "Generated new authentication token" not in done.stderr
    tokens = list(home.rglob("*token*"))
    assert tokens, "Ray created no token file under the temporary HOME"
