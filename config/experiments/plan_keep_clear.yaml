# ours_plan whose plan features' check also counts standing still inside an
# intersection's box as a collision (the shield's keep_clear), the check the
# plan_budget150k runs were trained and evaluated with.
model: {plan_features: true, plan_keep_clear: true}
