# Side experiment: 4x more PPO updates per environment step than Table I (n_steps 1024).
n_steps: 256
