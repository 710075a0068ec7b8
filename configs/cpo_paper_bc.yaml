# CPO at r = 0.05 with the paper's behaviour-cloning recipe instead of dexsafe's: 25 demonstrations and the
# policy's initial std from the demo actions' spread, clipped at the authors' 0.05. With dexsafe's scripted
# expert this start does not learn within 100 iterations (docs/learning.md); kept to show why the default differs.
extends: cpo
name: cpo_paper_bc_r005
demos:
  episodes: 25
bc:
  std_source: actions
  min_std: 0.05
