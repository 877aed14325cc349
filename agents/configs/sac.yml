# SAC hyperparameters for flutter-env, in rl-baselines3-zoo's format (hyperparams/sac.yml).
#
# The TwoPlateWing-v0 entry is usable by rl-zoo3 as it is:
#   python -m rl_zoo3.train --algo sac --env TwoPlateWing-v0 --gym-packages flutter_env \
#       --conf-file configs/sac.yml
# Entries "TwoPlateWing-v0/<scenario>" are flutter-env scenarios (see configs/ppo.yml).
#
# As for TD3 (configs/td3.yml): small noise (a target entropy far below SAC's default
# -dim(A), so that the exploration std settles near 0.01 of max_torque), the action scaled
# in the critic, the zero policy at the start, n-step returns.

TwoPlateWing-v0:
  n_envs: 32
  n_timesteps: 400000
  policy: agents.learning.policies.EquilibriumSACPolicy
  policy_kwargs:
    net_arch: {pi: [], qf: [64, 64]}
    state_scale: 20.0
    output_init: 0.0
    action_scale: 20.0
    optimizer_kwargs: {fused: true}
    log_std_init: -4.0
  normalize: {norm_obs: false, norm_reward: true}
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 300}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}
  learning_starts: 8
  buffer_size: 20000     # the last ~600 steps of the 32 envs: n-step returns of recent policies
  batch_size: 256
  learning_rate: lin_3e-4   # decaying to zero: the last updates small, as for PPO
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 4      # per step of the 32 envs: one update per 8 transitions
  n_steps: 10
  ent_coef: auto
  target_entropy: -14.0

TwoPlateWing-v0/smoke:
  n_envs: 2
  n_timesteps: 300
  batch_size: 32
  policy_kwargs: {net_arch: {pi: [], qf: [8]}}

# From the accelerometers with the history input (the last 8 readings and 8 own actions, agents.learning.memory)
# and privileged Q-networks: they also see the true state and the flow speed in training (privileged,
# agents.learning.privileged); the actor, and so the deployed policy, sees the history only.
TwoPlateWing-v0/sensors-privileged:
  env_kwargs: {observation: sensors, obs_noise: 0.01}
  history: {readings: 8, actions: 8}
  privileged: true
  policy: agents.learning.privileged.PrivilegedSACPolicy
  policy_kwargs: {state_scale: 4.5}
