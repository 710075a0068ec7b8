# CPO at r = 0.05 from the paper's behaviour-cloning recipe, kept to show why dexsafe's default differs.
# The recipe: 25 demonstrations and the policy's initial std from the demo actions' spread, clipped at the
# authors' 0.05. With dexsafe's scripted expert this start does not learn within 100 iterations (docs/learning.md).
extends: cpo
name: cpo_paper_bc_r005
demos:
  episodes: 25
bc:
  std_source: actions
  min_std: 0.05
