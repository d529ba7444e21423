# ours_plan whose plan features' check clears each candidate against the SVs'
# constant-velocity futures alone (the shipped ours_plan checks the decoded futures
# too): what the predictor's futures add to the planner's input.
model: {plan_features: true, plan_predictions: cv}
