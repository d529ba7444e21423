"""Model sizes shared by the training tests."""

#: A small model (JointPPOConfig architecture fields): fast to trace, train and compare.
SMALL = {
    "d_model": 16,
    "n_heads": 2,
    "intention_dim": 8,
    "pred_hidden": 32,
    "policy_hidden": 32,
    "policy_heads": 2,
}
