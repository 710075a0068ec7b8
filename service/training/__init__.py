"""The training and evaluation driver and the run directory it writes.

- `driver`: `train` (behaviour cloning, then the iterations, resumable) and its three parts;
- `runs`: the run directory: resolved config, checkpoints, the final policy;
- `metrics`: every metric key a run writes, declared once, and metrics.csv + TensorBoard;
- `evaluate`: the policy mean on seeded evaluation episodes; `stats`: the 95 % intervals of every report;
- `trace`: one episode with the shield off and on, for `dexsafe eval`'s figure.
"""
