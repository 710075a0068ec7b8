"""The front page (issue 37 items 7, 9, 11): a README of about a screen that keeps the two fresh-machine commands
exactly, names the learners, links only to what exists, points nowhere outside the project, and states the quick
start's time once."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text()
INSTALL_AND_RUN = "python3 -m venv .venv && .venv/bin/pip install -e . && .venv/bin/dexsafe train"
TESTS = "python3 -m venv .venv && .venv/bin/pip install -e '.[dev]' && .venv/bin/python -m pytest"
#: Pages being written by other engineers as this one was (issue 34's RLlib adapter).
COMING = {"docs/rllib.md"}


def _code_blocks(text: str) -> list[str]:
    return re.findall(r"```bash\n(.*?)```", text, flags=re.S)


def test_the_readme_is_about_a_screen_with_the_two_commands_exactly():
    assert len(README.splitlines()) < 200  # it was 439
    blocks = [b.strip() for b in _code_blocks(README)]
    assert INSTALL_AND_RUN in blocks and TESTS in blocks
    # .ci/run runs that same test command (with the CI's extras installed first)
    assert ".venv/bin/python -m pytest" in (ROOT / ".ci/run").read_text()


def test_the_readme_names_the_learners_and_the_libraries():
    for needed in ("`trpo_lag`", "`trpo_pid`", "`cpo`", "`trpo`", "pip install -e '.[rllib]'", "docs/rllib.md"):
        assert needed in README, needed
    assert "## Libraries we chose, and why" in README
    assert "49-81 iterations" in README and "110-133" in README and "99 %" in README


def test_links_go_to_files_in_the_project_and_nothing_points_outside_it():
    for page in ("README.md", "docs/results.md", "docs/usage.md"):
        text = (ROOT / page).read_text()
        assert "../shared" not in text, page  # a user's clone has no such folder
        for link in re.findall(r"\]\(([^)#]+)\)", text):
            if link.startswith("http"):
                continue
            target = ((ROOT / page).parent / link).resolve()
            if str(target.relative_to(ROOT)) in COMING:
                continue
            assert target.exists(), f"{page} links to {link}, which does not exist"


def test_the_quick_starts_time_is_stated_once():
    """It was "about three minutes" in configs/quickstart.yaml, "a few minutes" in --help, and 3:45 and 6:16 in the
    README: now one measured figure with its conditions, in the README."""
    assert len(re.findall(r"\d+ min \d+ s", README)) == 1
    assert "load average" in README and "2026-12-24" in README
    assert "minute" not in (ROOT / "configs/quickstart.yaml").read_text()
    from service.cli import main

    assert "minute" not in (main.__doc__ or "")
