"""Sweeps: a grid of `dexsafe train` runs on Ray Tune, each evaluated twice over, and the report drawn from them.

- `spec`: the sweep file (base preset, grid of `--set` overrides, seeds), validated whole before anything starts;
- `counting` and `evaluate`: the final policy's seeded roll-outs, violations counted by Eq. 1 and by the
  authors' code on the same episodes;
- `trial`: one trial (train, resume, evaluate) in its run directory, as a Tune function trainable;
- `tune`, `progress`, `index`: the Tuner, its progress lines and bar, and `trials.csv`;
- `paper`, `report`, `figures`: `dexsafe report`, the paper's Fig. 3-5 and a table, against the authors' logs;
- `cli`: the `sweep` and `report` subcommands.

A sweep directory:

    SWEEP_DIR/
      sweep.yaml          the sweep as run (file, --set, --seeds), written first; `--resume` reads it
      trials.csv          one row per trial: settings, seed, status, iterations done, last numbers
      trials/ID/          each trial's run directory, as `dexsafe train` writes it, plus evaluation.json
      logs/ID.log         each trial's training output
      tune/               Ray Tune's own storage (experiment state, per-trial results)
      report/             what `dexsafe report` writes (figures, report.md)
"""
