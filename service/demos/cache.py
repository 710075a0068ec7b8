"""The run's demonstrations: a file named in the config, or the scripted expert's, generated once and cached."""

from __future__ import annotations

import os
from pathlib import Path

from service.config import ConfigError, RunConfig
from service.demos.episodes import DemoSet
from service.demos.files import load_demos, save_demos
from service.demos.generate import generate_demos

#: Bump when the scripted expert changes, so cached demonstrations of an older expert are not reused.
EXPERT_DEMOS_VERSION = 1


def cache_dir() -> Path:
    """Where generated demonstrations are kept between runs: $DEXSAFE_CACHE, else ~/.cache/dexsafe."""
    return Path(os.environ.get("DEXSAFE_CACHE", Path.home() / ".cache" / "dexsafe"))


def resolve_demos(config: RunConfig) -> DemoSet:
    """The run's demonstrations: a file, or the scripted expert's (generated once, then read from the cache)."""
    source = config.demos.source
    if source != "expert":
        path = Path(source)
        if not path.is_file():
            raise ConfigError(f"demos.source = {source!r}: no such file (or use 'expert')")
        demos = load_demos(path)
        print(f"dexsafe: {len(demos)} demonstrations from {path}", flush=True)
    else:
        d = config.demos
        noise = f"-noise{d.action_noise:g}" if d.action_noise > 0 else ""
        cached = cache_dir() / f"expert-v{EXPERT_DEMOS_VERSION}-n{d.episodes}-s{d.seed}{noise}.npz"
        try:
            demos = load_demos(cached)
            print(f"dexsafe: {len(demos)} scripted-expert demonstrations from the cache {cached}", flush=True)
        except (OSError, ValueError):
            print(
                f"dexsafe: generating {config.demos.episodes} scripted-expert demonstrations (once; cached in "
                f"{cached.parent})",
                flush=True,
            )
            demos = generate_demos(d.episodes, d.seed, progress=True, action_noise=d.action_noise)
            cached.parent.mkdir(parents=True, exist_ok=True)
            save_demos(cached, demos)
    return demos
