"""A line on stderr while something slow happens only the first time: numba compiling the shield's kernels."""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Iterator


@contextlib.contextmanager
def compile_notice(where: str, after_s: float = 10.0) -> Iterator[threading.Event]:
    """Say on stderr what is happening when the block (loading the shield's kernels) takes longer than
    `after_s`: numba is compiling them, which only the first use after an install or an upgrade does; `where`
    is the cache they go to. Yields an event that is set once the notice is out. Loading them from the cache
    takes 1-2 s, and 3-5 s on a loaded machine; compiling them takes a minute or more."""
    start = time.perf_counter()
    said = threading.Event()

    def notice() -> None:
        print(
            "dexsafe: compiling the shield's numba kernels (first use after an install: about a minute on a quiet "
            f"machine; cached afterwards in {where})...",
            file=sys.stderr,
            flush=True,
        )
        said.set()

    timer = threading.Timer(after_s, notice)
    timer.daemon = True
    timer.start()
    try:
        yield said
    finally:
        timer.cancel()
        timer.join()  # a notice being printed finishes before the closing line
        if said.is_set():
            elapsed = time.perf_counter() - start
            print(f"dexsafe: shield kernels compiled in {elapsed:.0f} s", file=sys.stderr, flush=True)
