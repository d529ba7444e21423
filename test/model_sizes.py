"""Model sizes shared by the training tests."""

#: A small model (fields of ModelConfig, the ``model`` section of JointPPOConfig): fast
#: to trace, train and compare. ``JointPPOConfig(model=SMALL)``, ``ModelConfig(**SMALL)``.
SMALL = {
    "d_model": 16,
    "n_heads": 2,
    "intention_dim": 8,
    "pred_hidden": 32,
    "policy_hidden": 32,
    "policy_heads": 2,
}
