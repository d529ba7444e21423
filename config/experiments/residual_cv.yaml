# Side experiment: the trajectory decoder predicts the residual over constant velocity.
model: {residual_cv: true}
