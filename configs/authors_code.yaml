# CPO with the constraint as the authors' code computes it, for comparison with their logs.
# As in their code (see shared/reference/README.md): t in metres (so the upper bound never triggers), the
# current ball as the far end, and the constraint checked only while the ball is on the table.
extends: cpo
name: cpo_authors_code_r005
constraint:
  axial: metres
  far_end: current_ball
  active: while_on_table
