# ours_plan: the policy also gets each candidate maneuver's prediction-based check (the
# time to its first predicted collision against the decoded SV futures, as a fraction of
# 3.2 s), in the ego row's intention slot. Everything else as Table II's ours.
model: {plan_features: true}
