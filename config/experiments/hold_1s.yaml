# Held maneuvers: one decision per second (5 env steps at 5 Hz), the predictor at 5 Hz.
model: {decision_period: 5}
