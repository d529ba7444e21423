# Side experiment: an entropy bonus (Table I: 0).
ent_coef: 0.01
