"""Distributed rollouts: one worker's batched engine (`runner`), the pool of Ray workers that returns exactly N
episodes per iteration (`pool`), and connecting to Ray (`cluster`)."""
