"""Typed configuration of a joint training run (CleanRL style: one docstring per field).

Defaults follow the paper's Table I (γ 0.99, learning rate 5e-4, batch 64, 1024 steps
per rollout, entropy 0, value coefficient 0.5) and the usual PPO values for what the
paper leaves open (clip 0.2, GAE λ 0.95, 10 epochs). ``config/train_default.yaml`` holds
the same values; :func:`load_config` merges a YAML file (and then explicit overrides)
over these defaults and rejects unknown keys.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from intent_decision.features.spectral import SpectralConfig
from intent_decision.models.networks import ModelConfig

METHODS = ("ours", "ppo_ablation")
#: Where the training envs and their inference run
#: (:func:`~intent_decision.learning.collectors.make_collector`).
ENV_LAYOUTS = ("collectors", "ray")


def check_env_layout(layout: str) -> str:
    """``layout`` if it is one of :data:`ENV_LAYOUTS`, else a ``ValueError``."""
    if layout not in ENV_LAYOUTS:
        raise ValueError(f"env_layout must be one of {', '.join(ENV_LAYOUTS)}, got {layout!r}")
    return layout


@dataclass
class JointPPOConfig:
    """Everything that defines a run of :class:`~intent_decision.learning.joint_ppo.JointPPO`."""

    # --- experiment ---
    scenario: str = "straight_road"
    """Scenario name (see :mod:`intent_decision.scenarios`)."""
    method: str = "ours"
    """``ours`` (intentions fed to the policy, predictor trained jointly) or
    ``ppo_ablation`` (same code, no intentions, no predictor update)."""
    total_timesteps: int = 200_000
    """Environment steps (decisions, summed over all envs) to train for."""
    seed: int = 0
    """Run seed: torch / numpy / python RNGs and the training episode seeds."""
    torch_threads: int = 1
    """``torch.set_num_threads`` of the learner during updates (0: all cores, split between
    the predictor's subprocess and the policy's update). Collection always uses 1 thread
    (the other collector processes need the other cores); on a shared 2 vCPU VM 2 intra-op
    threads were 12x *slower* (oversubscription), hence 1 per update thread. Checkpoints
    always record 1 thread for inference."""
    # --- rollout ---
    n_envs: int = 2
    """Parallel environments (where they run: ``env_layout``)."""
    n_steps: int = 1024
    """Steps per environment per rollout (SB3 semantics: a rollout is n_envs * n_steps)."""
    # --- PPO (Table I) ---
    gamma: float = 0.99
    """Discount factor γ."""
    gae_lambda: float = 0.95
    """GAE λ."""
    learning_rate: float = 5e-4
    """Adam learning rate of the actor and the critic."""
    batch_size: int = 64
    """Minibatch size (transitions) of each gradient step."""
    n_epochs: int = 10
    """Passes over each rollout (E of Algorithm 1)."""
    clip_coef: float = 0.2
    """PPO clipping ε of eq. (8)."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient."""
    vf_coef: float = 0.5
    """Value-loss coefficient."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip of every update (predictor, actor, critic)."""
    norm_adv: bool = True
    """Normalise advantages per minibatch."""
    target_kl: float | None = None
    """Stop the epochs of a rollout early once the approximate KL exceeds this (None: off)."""
    # --- predictor ---
    pred_lr: float = 5e-4
    """Adam learning rate of the spectrum attention net and trajectory decoder."""
    pred_max_svs: int = 256
    """At most this many SV histories (a random subset of the minibatch's SVs that have
    a target) per predictor step; 0 = all (~8 per transition, 512 per minibatch). Bounds
    the predictor's share of the update time."""
    pred_subprocess: bool = True
    """Run the predictor's steps of each update in a forked subprocess, concurrently with
    the policy's (Linux; elsewhere, or False: in the learner's process, after them).
    Same minibatches and random numbers either way."""
    env_layout: str = "collectors"
    """Where the training envs and their inference run: ``collectors`` (the envs split
    between one process per core, the learner's and forked ones, each stepping its envs
    and computing their actions with the shared, current weights:
    :mod:`~intent_decision.learning.collectors`) or ``ray`` (as ``collectors``, the
    slices beyond the learner's stepped by Ray actors, on any node of a Ray cluster:
    :mod:`~intent_decision.learning.ray_collectors`). The same rollouts to float32
    rounding."""
    horizon: int = 16
    """History / prediction horizon H [steps] (3.2 s at 5 Hz)."""
    n_fft: int = 8
    """STFT window length."""
    hop_length: int = 2
    """STFT hop."""
    window: str = "hann"
    """STFT window (hann or hamming)."""
    position_scale: float = 50.0
    """Predictor position normalisation [m]."""
    velocity_scale: float = 20.0
    """Predictor velocity normalisation [m/s]."""
    # --- architecture ---
    d_model: int = 32
    """Token width of the spectrum attention net."""
    n_heads: int = 4
    """Attention heads of the spectrum attention net."""
    intention_dim: int = 16
    """D: intention vector width per SV."""
    pred_hidden: int = 128
    """Hidden width of the intention and trajectory decoders."""
    policy_hidden: int = 64
    """Per-vehicle encoder / ego-attention width of actor and critic."""
    policy_heads: int = 4
    """Ego-attention heads of actor and critic."""
    decision_period: int = 1
    """Env steps each maneuver is held for (1: the paper's decision at every 0.2 s step;
    5: a decision every 1 s). The trajectory buffer and the predictor keep the env's
    5 Hz; PPO's transitions are the decisions, with the rewards of the held steps
    discounted by ``gamma`` per env step into one, and ``gamma ** decision_period``
    between decisions. Saved in the model config: evaluation and the nodes hold alike."""
    residual_cv: bool = False
    """Trajectory decoder = constant-velocity extrapolation + learned residual (see
    :class:`~intent_decision.models.networks.ModelConfig`); False: the paper's decoder."""
    plan_features: bool = False
    """Beyond the paper (row ``ours_plan``): actor and critic also get each candidate
    maneuver's prediction-based check, the time to its first predicted collision
    against the decoded SV futures (see
    :class:`~intent_decision.models.networks.ModelConfig`)."""
    reward: dict[str, float] = dataclasses.field(default_factory=dict)
    """Training-only overrides of the scenario's reward weights, e.g. ``{w_col: -20}``
    (keys from :data:`~intent_decision.scenarios.config.REWARD_FIELDS`; evaluation metrics
    do not use the reward). Empty: the scenario's own weights."""
    init_checkpoint: str | None = None
    """Checkpoint whose weights the run starts from (same model config), e.g. the
    teacher warm start of ``intent-decision teach``; None: a fresh initialisation."""
    decode_at_inference: bool = False
    """Saved in the checkpoint: the evaluation policy also decodes trajectories (display)."""
    # --- logging / checkpoints ---
    checkpoint_every: int = 10
    """Write ``checkpoints/step_<global_step>.pt`` every this many rollouts (0: only final)."""
    progress_bar: bool = True
    """Show a tqdm progress bar."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        for name in (
            "n_envs",
            "n_steps",
            "batch_size",
            "n_epochs",
            "total_timesteps",
            "decision_period",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        check_env_layout(self.env_layout)
        if self.plan_features and not self.use_intentions:
            raise ValueError("plan_features needs the predictor: method ours")
        self.spectral_config().validate()
        from intent_decision.scenarios.config import check_reward_overrides

        self.reward = check_reward_overrides(self.reward)

    @property
    def use_intentions(self) -> bool:
        return self.method == "ours"

    @property
    def rollout_size(self) -> int:
        return self.n_envs * self.n_steps

    def spectral_config(self, dt: float = 0.2) -> SpectralConfig:
        return SpectralConfig(
            horizon=self.horizon,
            n_fft=self.n_fft,
            hop_length=self.hop_length,
            window=self.window,
            position_scale=self.position_scale,
            velocity_scale=self.velocity_scale,
            dt=dt,
        )

    def model_config(self, n_svs: int, dt: float) -> ModelConfig:
        return ModelConfig(
            n_svs=n_svs,
            spectral=self.spectral_config(dt),
            d_model=self.d_model,
            n_heads=self.n_heads,
            intention_dim=self.intention_dim,
            pred_hidden=self.pred_hidden,
            policy_hidden=self.policy_hidden,
            policy_heads=self.policy_heads,
            use_intentions=self.use_intentions,
            residual_cv=self.residual_cv,
            decision_period=self.decision_period,
            plan_features=self.plan_features,
        )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _field_names() -> set[str]:
    return {f.name for f in dataclasses.fields(JointPPOConfig)}


def merge_config(
    base: JointPPOConfig, updates: dict[str, Any], source: str = "overrides"
) -> JointPPOConfig:
    """A copy of ``base`` with ``updates``; unknown keys raise a one-line ``ValueError``."""
    unknown = sorted(set(updates) - _field_names())
    if unknown:
        raise ValueError(f"{source}: unknown config key(s): {', '.join(unknown)}")
    return dataclasses.replace(base, **updates)


def load_config(
    path: str | Path | None = None, overrides: dict[str, Any] | None = None
) -> JointPPOConfig:
    """Defaults, then the YAML file ``path`` (a mapping of field names), then ``overrides``
    (``None`` values are skipped)."""
    config = JointPPOConfig()
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"config file not found: {path}")
        data = yaml.safe_load(path.read_text()) or {}
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a mapping of config keys")
        config = merge_config(config, data, str(path))
    if overrides:
        config = merge_config(config, {k: v for k, v in overrides.items() if v is not None})
    return config


def dump_config(config: JointPPOConfig, path: str | Path) -> None:
    """Write ``config`` as YAML (the run dir's ``config.yaml``)."""
    Path(path).write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
