# TD3 hyperparameters for flutter-env, in rl-baselines3-zoo's format (hyperparams/td3.yml).
#
# The TwoPlateWing-v0 entry is usable by rl-zoo3 as it is:
#   python -m rl_zoo3.train --algo td3 --env TwoPlateWing-v0 --gym-packages flutter_env \
#       --conf-file configs/td3.yml
# Entries "TwoPlateWing-v0/<scenario>" are flutter-env scenarios (see configs/ppo.yml).
#
# What matters here (README, "Learned control"): the stabilizing torques are a few percent of
# max_torque, so every noise is small (exploration noise_std, target_policy_noise), the
# critic sees the action scaled to the size of the scaled state (action_scale), the actor
# starts from the zero policy (output_init: 0) and n-step returns carry the slow effect of
# one action on the cost (n_steps) past the critic's fitting noise.

TwoPlateWing-v0:
  n_envs: 32
  n_timesteps: 200000
  policy: agents.learning.policies.EquilibriumTD3Policy
  policy_kwargs:
    net_arch: {pi: [], qf: [64, 64]}
    state_scale: 20.0
    squash: clip
    output_init: 0.0
    action_scale: 20.0
    optimizer_kwargs: {fused: true}
  normalize: {norm_obs: false, norm_reward: true}
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 300}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}
  noise_type: normal
  noise_std: 0.01
  learning_starts: 8
  buffer_size: 20000     # the last ~600 steps of the 32 envs: n-step returns of recent policies
  batch_size: 256
  learning_rate: 0.0003
  gamma: 0.99
  tau: 0.005
  train_freq: 1
  gradient_steps: 4      # per step of the 32 envs: one update per 8 transitions
  n_steps: 10
  policy_delay: 2
  target_policy_noise: 0.01
  target_noise_clip: 0.03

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
  policy: agents.learning.privileged.PrivilegedTD3Policy
  policy_kwargs: {state_scale: 4.5}
