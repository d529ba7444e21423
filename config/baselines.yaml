# Stable-Baselines3 baselines of the paper's Table II (DQN, A2C, PPO), with Table I's
# hyperparameters. Read by intent_decision.learning.baselines.load_config().
#
# Layout: `method: {param: value}`. Every key of a method section is passed verbatim to the
# SB3 algorithm's constructor, except the harness keys n_envs, vec_env, net_arch, reward
# and observation (state: the (9, 7) state matrix; sb3_ppo_plan only: ego_check, state_check).
# `common` is only a YAML anchor merged into each method. Table I values are marked [T1]; everything else is a documented
# choice (SB3 default unless stated otherwise).
#
# The top-level `reproduce` section (not a method) is the plan of `intent-decision
# reproduce`, the one list of the Table II runs: seeds per method, training budget per
# scenario and the evaluation protocol.

common: &common
  gamma: 0.99            # [T1] discount factor
  learning_rate: 5.0e-4  # [T1] Adam learning rate (all networks use Adam, Sec. IV)
  n_envs: 2              # environments stepped per update (vectorised)
  vec_env: dummy         # dummy | subproc: DummyVecEnv measured faster on 2 shared cores
  net_arch: [256, 256]   # MLP on the flattened (9, 7) state matrix; not in Table I

sb3_dqn:
  <<: *common
  batch_size: 64                  # [T1]
  exploration_final_eps: 0.1      # [T1] exploration rate: epsilon after the decay
  exploration_initial_eps: 1.0    # SB3 default
  exploration_fraction: 0.1       # SB3 default: epsilon decays 1.0 -> 0.1 over the first 10%
  target_update_interval: 5000    # [T1] target network update frequency, in env steps
  buffer_size: 50000              # choice: ~2.5% of a 2M budget, ~170 straight-road episodes
  learning_starts: 1000           # choice: ~25 random episodes before the first update
  train_freq: 1                   # SB3 default: one update per vector step (= n_envs env steps)
  gradient_steps: 1               # SB3 default

sb3_a2c:
  <<: *common
  # Table I's "number of steps 1024" is SB3's n_steps, i.e. PER ENVIRONMENT: one update
  # uses n_steps * n_envs = 2048 transitions, as for PPO (SB3's own convention). A2C has no
  # minibatches, so Table I's batch size 64 does not apply (one gradient step per rollout).
  n_steps: 1024                   # [T1]
  ent_coef: 0.0                   # [T1]
  vf_coef: 0.5                    # [T1]
  use_rms_prop: false             # Adam, not SB3's default RMSprop (Sec. IV: Adam everywhere)
  gae_lambda: 1.0                 # SB3 A2C default (plain n-step returns)
  max_grad_norm: 0.5              # SB3 default

sb3_ppo: &sb3_ppo
  <<: *common
  n_steps: 1024                   # [T1] per environment: rollout of 1024 * n_envs = 2048
  batch_size: 64                  # [T1] minibatch size
  ent_coef: 0.0                   # [T1]
  vf_coef: 0.5                    # [T1]
  n_epochs: 10                    # SB3 default
  clip_range: 0.2                 # SB3 default
  gae_lambda: 0.95                # SB3 default
  max_grad_norm: 0.5              # SB3 default

sb3_ppo_plan:
  # beyond the paper: sb3_ppo with the candidates' check of ppo_ablation_plan (each
  # maneuver's time to a predicted collision with the SVs at constant velocity) appended
  # to the ego's row of the state matrix
  <<: *sb3_ppo
  # ego_check: the ego's row with the check, (1, 7 + 5); state_check: the whole state
  # matrix with it, (9, 7 + 5), learns less on the intersections
  # (results/experiments/sb3_plan_inputs)
  observation: ego_check

reproduce:
  # The plan of `intent-decision reproduce` (full mode; each run a Ray task): exactly the
  # runs behind the shipped results/table2.md (results/training_runs.md lists them).
  # Optional `config: {method: {field: value}}` overrides a method's training config.
  # seeds trained per method (each seed is one run; Table II aggregates over them): a
  # list (every scenario) or {scenario: [seeds]} (those scenarios only)
  seeds:
    ours: [1, 2, 3]
    ours_plan: [1, 2, 3]
    # its teacher costs most of a run (docs/training.md)
    ours_teacher: [1, 2, 3]
    ppo_ablation: [1, 2, 3]
    ppo_ablation_plan: [1, 2, 3]
    sb3_ppo: [1, 2, 3]
    sb3_ppo_plan: [1, 2, 3]
    sb3_dqn: [1]
    sb3_a2c: [1]
  # environment steps per run, per scenario (the same for every method of a scenario)
  timesteps:
    straight_road: 60000
    intersection_v0: 30000
    intersection_v1: 20000
    roundabout: 20000
  eval_episodes: 100
  eval_seed: 10000
