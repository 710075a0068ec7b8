"""Figure code, below everything that draws: the command line (`service.cli`) and the sweep report
(`service.sweep.figures`) take their figures from here, and nothing here imports either.

- `run`: one run's training curves (curves.png) and its evaluation (eval.png);
- `trace`: one evaluation episode with the shield off and on (eval_trace.png).
"""
