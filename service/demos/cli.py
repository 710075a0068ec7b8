"""`dexsafe demos`: generate scripted-expert demonstrations into a file, checking the destination first."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from service.demos.files import save_demos
from service.demos.generate import generate_demos


def demos_main(episodes: int, out: str | Path, seed: int = 0, keep_failed: bool = False) -> dict[str, Any]:
    """`dexsafe demos`: generate `episodes` expert demos, save them to `out`, return a summary."""
    out = Path(out)
    if out.suffix not in (".npz", ".safetensors"):
        raise ValueError(f"--out must end in .npz or .safetensors, got {out.name!r}")
    if not out.parent.is_dir():  # found out now, not after minutes of generating
        raise ValueError(f"--out {out}: the folder {out.parent} does not exist")
    if out.is_dir():
        raise ValueError(f"--out {out} is a directory")
    start = time.perf_counter()
    demos = generate_demos(episodes, seed, only_successful=not keep_failed, progress=True)
    save_demos(out, demos)
    seconds = time.perf_counter() - start
    return {
        "path": str(out),
        "episodes": len(demos),
        "attempts": demos.metadata["attempts"],
        "success_rate": demos.success_rate,
        "steps": demos.num_steps,
        "seconds": round(seconds, 2),
        "seconds_per_demo": round(seconds / len(demos), 3),
    }
