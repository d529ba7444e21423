"""Typed configuration of a joint training run (CleanRL style: one docstring per field).

Defaults follow the paper's Table I (γ 0.99, learning rate 5e-4, batch 64, 1024 steps
per rollout, entropy 0, value coefficient 0.5) and the usual PPO values for what the
paper leaves open (clip 0.2, GAE λ 0.95, 10 epochs). The architecture is one nested
section, ``model`` (:class:`~intent_decision.models.networks.ModelConfig` with its
``spectral`` :class:`~intent_decision.features.spectral.SpectralConfig`), whose fields
and defaults are defined there only. ``config/train_default.yaml`` holds the same
values::

    n_steps: 1024
    model:
      d_model: 32
      spectral:
        n_fft: 8

:func:`load_config` merges a YAML file (and then explicit overrides) over these
defaults, nested mappings key by key (``model: {d_model: 16}`` keeps the other model
fields; an override may also name a nested field by a dotted key, ``model.d_model``),
and rejects unknown keys at any level with a line naming the key path.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from intent_decision.features.spectral import SpectralConfig
from intent_decision.methods import LEARNERS
from intent_decision.models.config import check_at_least_one
from intent_decision.models.networks import ModelConfig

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
    """The learner's variant (:data:`~intent_decision.methods.LEARNERS`): ``ours``
    (intentions fed to the policy, predictor trained jointly) or ``ppo_ablation`` (same
    code, no intentions, no predictor update)."""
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
    # --- architecture ---
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    """Architecture of predictor, trajectory decoder and policy: a
    :class:`~intent_decision.models.networks.ModelConfig` (its fields and defaults, with
    the history and STFT in its ``spectral`` section,
    :class:`~intent_decision.features.spectral.SpectralConfig`); YAML: a ``model:``
    mapping (``spectral:`` inside it) of the fields to change. A mapping is accepted here
    too (merged over the defaults). Not set in a training config:
    ``n_svs``, ``spectral.dt`` (from the scenario) and ``use_intentions`` (from
    ``method``): :meth:`model_config` adds them when the learner builds the model."""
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
        if isinstance(self.model, Mapping):
            self.model = _merge(ModelConfig(), nest_keys(self.model), "model.", "model")
        if not isinstance(self.model, ModelConfig):
            raise ValueError(f"model must be a ModelConfig or a mapping, got {self.model!r}")
        for path, value in _derived_values(self.model).items():
            if value != _DERIVED_DEFAULTS[path]:
                raise ValueError(_derived_error("model", path))
        if self.method not in LEARNERS:
            raise ValueError(f"method must be one of {LEARNERS}, got {self.method!r}")
        check_at_least_one(self, ("n_envs", "n_steps", "batch_size", "n_epochs", "total_timesteps"))
        check_env_layout(self.env_layout)
        model = self.model
        if model.plan_features and not self.use_intentions and model.plan_predictions != "cv":
            raise ValueError(
                "plan_features without the predictor (method ppo_ablation) check "
                "constant velocity alone: model.plan_predictions must be cv"
            )
        self.model.spectral.validate()
        from intent_decision.scenarios.config import check_reward_overrides

        self.reward = check_reward_overrides(self.reward)

    @property
    def use_intentions(self) -> bool:
        return self.method == "ours"

    @property
    def rollout_size(self) -> int:
        return self.n_envs * self.n_steps

    def model_config(self, n_svs: int, dt: float) -> ModelConfig:
        """The model the learner builds for a scenario with ``n_svs`` SV rows and ``dt``
        between samples: :attr:`model` with those and ``use_intentions`` of ``method``."""
        return dataclasses.replace(
            self.model,
            n_svs=int(n_svs),
            use_intentions=self.use_intentions,
            spectral=dataclasses.replace(self.model.spectral, dt=float(dt)),
        )

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain data, ``model`` nested (``spectral`` inside it), without
        the model fields a training config does not set: what :func:`dump_config` writes
        and checkpoints keep in ``training["config"]``; :meth:`from_dict` reads it back."""
        data = dataclasses.asdict(self)
        for path in DERIVED_MODEL_FIELDS:
            *parents, name = path.split(".")
            section = data["model"]
            for parent in parents:
                section = section[parent]
            del section[name]
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> JointPPOConfig:
        """A config from a saved ``training["config"]``: the nested form of
        :meth:`to_dict`, or the flat form of earlier versions (the architecture fields
        beside the others, e.g. ``d_model`` for ``model.d_model``). Keys this version does
        not know (fields since removed) and the model fields set by the learner are
        dropped; the values are checked as in :func:`merge_config`."""
        nested = nest_keys(lift_flat_model_fields(data))
        return merge_config(cls(), _known_only(cls(), nested), "saved config")


#: Model fields the learner sets (from the scenario and the method), never a training
#: config: they are no keys of ``to_dict`` and a YAML that sets them is rejected.
DERIVED_MODEL_FIELDS: dict[str, str] = {
    "n_svs": "the scenario's surrounding-vehicle rows",
    "use_intentions": "the method",
    "spectral.dt": "the scenario's policy frequency",
}
_DERIVED_DEFAULTS: dict[str, Any] = {
    "n_svs": ModelConfig.n_svs,
    "use_intentions": ModelConfig.use_intentions,
    "spectral.dt": SpectralConfig.dt,
}
#: The architecture fields of earlier versions' flat configs -> their key path now.
FLAT_MODEL_FIELDS: dict[str, str] = {
    **{
        f.name: f"model.spectral.{f.name}"
        for f in dataclasses.fields(SpectralConfig)
        if f"spectral.{f.name}" not in DERIVED_MODEL_FIELDS
    },
    **{
        f.name: f"model.{f.name}"
        for f in dataclasses.fields(ModelConfig)
        if f.name != "spectral" and f.name not in DERIVED_MODEL_FIELDS
    },
}


def _derived_values(model: ModelConfig) -> dict[str, Any]:
    return {
        "n_svs": model.n_svs,
        "use_intentions": model.use_intentions,
        "spectral.dt": model.spectral.dt,
    }


def _derived_error(source: str, path: str) -> str:
    return (
        f"{source}: model.{path} is not set in a training config "
        f"(the learner takes it from {DERIVED_MODEL_FIELDS[path]})"
    )


def nest_keys(updates: Mapping[str, Any]) -> dict[str, Any]:
    """Dotted keys as nested mappings, e.g. ``{"model.spectral.n_fft": 16}`` ->
    ``{"model": {"spectral": {"n_fft": 16}}}``; nested mappings are merged (a later key
    wins over an earlier one)."""
    out: dict[str, Any] = {}
    for key, value in updates.items():
        *parents, name = str(key).split(".")
        if isinstance(value, Mapping):
            value = nest_keys(value)
        section = out
        for parent in parents:
            child = section.get(parent)
            if not isinstance(child, dict):
                child = section[parent] = {}
            section = child
        if isinstance(value, dict) and isinstance(section.get(name), dict):
            section[name] = deep_merge(section[name], value)
        else:
            section[name] = value
    return out


def deep_merge(base: Mapping[str, Any], updates: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``updates`` over it, nested mappings merged key by key."""
    out = dict(base)
    for key, value in updates.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def lift_flat_model_fields(data: Mapping[str, Any]) -> dict[str, Any]:
    """A saved config of the flat form (architecture fields at the top level) with those
    fields moved to their key paths (:data:`FLAT_MODEL_FIELDS`); the nested form as is."""
    flat = {FLAT_MODEL_FIELDS[k]: v for k, v in data.items() if k in FLAT_MODEL_FIELDS}
    rest = {k: v for k, v in data.items() if k not in FLAT_MODEL_FIELDS}
    return deep_merge(nest_keys(flat), nest_keys(rest))


def _known_only(obj: Any, updates: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``updates`` without the keys that are no field of ``obj`` (at any level) and
    without the model fields the learner sets."""
    names = {f.name for f in dataclasses.fields(obj)}
    out = {}
    for key, value in updates.items():
        path = prefix + key
        if key not in names or path.removeprefix("model.") in DERIVED_MODEL_FIELDS:
            continue
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current) and isinstance(value, Mapping):
            value = _known_only(current, value, path + ".")
        out[key] = value
    return out


def _with_hint(path: str) -> str:
    """An unknown key path, with the path of the architecture field of that name if any."""
    name = path.rsplit(".", 1)[-1]
    where = FLAT_MODEL_FIELDS.get(name)
    return f"{path} (the field is {where})" if where and where != path else path


def _merge(obj: Any, updates: Mapping[str, Any], prefix: str, source: str) -> Any:
    """A copy of the dataclass ``obj`` with the nested ``updates`` (a mapping for a
    dataclass section is merged into it, any other value replaces the field)."""
    names = {f.name for f in dataclasses.fields(obj)}
    unknown = [prefix + k for k in updates if k not in names]
    if unknown:
        hints = [_with_hint(k) for k in unknown]
        raise ValueError(f"{source}: unknown config key(s): {', '.join(hints)}")
    changes = {}
    for key, value in updates.items():
        path = prefix + key
        derived = path.removeprefix("model.")
        if path.startswith("model.") and derived in DERIVED_MODEL_FIELDS:
            raise ValueError(_derived_error(source, derived))
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current) and not isinstance(value, type(current)):
            if not isinstance(value, Mapping):
                raise ValueError(f"{source}: {path} must be a mapping of its fields")
            value = _merge(current, value, path + ".", source)
        changes[key] = value
    try:
        return dataclasses.replace(obj, **changes)
    except TypeError as exc:  # e.g. a string where a number belongs
        raise ValueError(f"{source}: {exc}") from None


def merge_config(
    base: JointPPOConfig, updates: Mapping[str, Any], source: str = "overrides"
) -> JointPPOConfig:
    """A copy of ``base`` with ``updates``: field names, with nested mappings for the
    ``model`` section (``{"model": {"d_model": 16}}`` changes ``model.d_model`` and keeps
    the other model fields) or dotted keys (``{"model.spectral.n_fft": 16}``). An unknown
    key, at any level, raises a one-line ``ValueError`` naming its path."""
    return _merge(base, nest_keys(updates), "", source)


def read_mapping_file(path: str | Path, kind: str, keys: str) -> dict[str, Any]:
    """The mapping of the YAML file ``path`` (an empty file: ``{}``).

    :raises FileNotFoundError: ``"<kind> file not found: <path>"``.
    :raises ValueError: a file of something else, ``"<path>: expected a mapping of <keys>"``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{kind} file not found: {path}")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of {keys}")
    return data


def load_config(
    path: str | Path | None = None, overrides: Mapping[str, Any] | None = None
) -> JointPPOConfig:
    """Defaults, then the YAML file ``path`` (a mapping of field names, the ``model:``
    section nested), then ``overrides`` (as for :func:`merge_config`; ``None`` values
    are skipped)."""
    config = JointPPOConfig()
    if path is not None:
        data = read_mapping_file(path, "config", "config keys")
        config = merge_config(config, data, str(Path(path)))
    if overrides:
        config = merge_config(config, {k: v for k, v in overrides.items() if v is not None})
    return config


def dump_config(config: JointPPOConfig, path: str | Path) -> None:
    """Write ``config`` as YAML (the run dir's ``config.yaml``; :func:`load_config` reads
    it back)."""
    Path(path).write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
