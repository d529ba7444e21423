# Default JointPPOConfig (intent_decision/learning/config.py documents every field).
# Table I of the paper: gamma, learning_rate, batch_size, ent_coef, vf_coef, n_steps.
# `train --config FILE` merges a file like this over the defaults, nested sections key by
# key (`model: {d_model: 16}` keeps the other model fields); unknown keys are errors.
scenario: straight_road
method: ours
total_timesteps: 200000
seed: 0
torch_threads: 1
n_envs: 2
n_steps: 1024
gamma: 0.99
gae_lambda: 0.95
learning_rate: 0.0005
batch_size: 64
n_epochs: 10
clip_coef: 0.2
ent_coef: 0.0
vf_coef: 0.5
max_grad_norm: 0.5
norm_adv: true
target_kl: null
pred_lr: 0.0005
pred_max_svs: 256
pred_subprocess: true
env_layout: collectors
model:  # the architecture (ModelConfig in intent_decision/models/networks.py)
  spectral:  # history and STFT (SpectralConfig in intent_decision/features/spectral.py)
    horizon: 16
    n_fft: 8
    hop_length: 2
    window: hann
    position_scale: 50.0
    velocity_scale: 20.0
  d_model: 32
  n_heads: 4
  intention_dim: 16
  pred_hidden: 128
  policy_hidden: 64
  policy_heads: 4
  decision_period: 1
  residual_cv: false
  plan_features: false
  plan_keep_clear: false
  plan_predictions: both
decode_at_inference: false
checkpoint_every: 10
progress_bar: true
