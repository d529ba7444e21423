# Side experiment: the trajectory decoder predicts the residual over constant velocity.
residual_cv: true
