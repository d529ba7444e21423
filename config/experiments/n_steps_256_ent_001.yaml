# Side experiment: both.
n_steps: 256
ent_coef: 0.01
