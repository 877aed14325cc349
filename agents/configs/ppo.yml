# PPO hyperparameters for flutter-env, in rl-baselines3-zoo's format (hyperparams/ppo.yml).
#
# The TwoPlateWing-v0 entry is usable by rl-zoo3 as it is:
#   python -m rl_zoo3.train --algo ppo --env TwoPlateWing-v0 --gym-packages flutter_env \
#       --conf-file configs/ppo.yml
# (flutter-env trains it with agents.learning.algorithms.FastPPO: SB3's PPO, the same updates in
# a leaner loop; rl-zoo3 with SB3's PPO.)
# Entries "TwoPlateWing-v0/<scenario>" are flutter-env scenarios: they hold only what
# differs from the env's entry, may set env_kwargs (rl-zoo3 takes those from
# --env-kwargs), and are read by `flutter-env train --scenario <scenario>` only.
#
# What matters on this problem (see README, "Learned control"):
# - EquilibriumMlpPolicy: observations scaled (state_scale) and zero torque at rest;
# - a small initial exploration noise (log_std_init -3): the noise costs more than
#   the whole initial-state cost otherwise; an entropy bonus keeps it from
#   collapsing (which stalls learning);
# - a failure penalty counting the remaining episode time (agents.learning.wrappers.FailurePenalty),
#   training episodes shorter (300 steps) than the evaluation ones (1000);
# - a learning rate decaying linearly to zero, and the best checkpoint by evaluation.

TwoPlateWing-v0:
  n_envs: 32
  n_timesteps: 800000
  policy: agents.learning.policies.EquilibriumMlpPolicy
  policy_kwargs:
    net_arch: {pi: [64, 64], vf: [64, 64]}
    log_std_init: -3.0
    state_scale: 20.0
    optimizer_kwargs: {fused: true}   # one fused Adam kernel: ~15 % off each update on the CPU
  normalize: {norm_obs: false, norm_reward: true}
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 300}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}
  n_steps: 128
  batch_size: 1024
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5

# 6.6 times the flutter speed: the flutter mode grows ~6x faster than at the default 0.3.
# More exploration (log_std_init -2) finds the stronger bending feedback this needs.
TwoPlateWing-v0/u1.0:
  env_kwargs: {flow_speed: 1.0}
  policy_kwargs: {log_std_init: -2.0}
  n_timesteps: 3000000

# The other preset of the paper (torsion springs 10x softer, bending 10x stiffer).
TwoPlateWing-v0/fig3:
  env_kwargs: {params: fig3, flow_speed: 0.3}

# A tight torque limit: LQR saturates for most initial states.
TwoPlateWing-v0/tight:
  env_kwargs: {max_torque: 0.05}

# Flow speed drawn per episode (observed): one policy for a range of speeds.
TwoPlateWing-v0/sampled:
  env_kwargs: {flow_speed: [0.2, 1.0]}
  policy_kwargs: {speed_scale: 2.0}
  n_timesteps: 3000000

# 3x the env steps per second of the default (128 envs x 64 steps, minibatches of 4096, 5 epochs:
# 10 gradient steps per 8192 env steps instead of 40 per 4096; a larger learning rate) for 3x the
# steps: about the default's wall time, and a lower cost (README, "Learned control";
# docs/learning/ppo-fast/ has the 5 seeds; python scripts/bench_train.py the rates).
TwoPlateWing-v0/fast:
  n_envs: 128
  n_steps: 64
  batch_size: 4096
  n_epochs: 5
  learning_rate: lin_6e-4
  n_timesteps: 2400000

# The default accelerometers with noise (no state observed): PPO on the last 8 observations
# (frame_stack), against LQG on the same episodes; configs/ppo_lstm.yml has the recurrent one.
TwoPlateWing-v0/sensors:
  env_kwargs: {observation: sensors, obs_noise: 0.01}
  frame_stack: 8
  policy_kwargs: {state_scale: 3.0}

# A few hundred steps with a small net: the CLI smoke test.
TwoPlateWing-v0/smoke:
  n_envs: 4
  n_timesteps: 512
  n_steps: 64
  batch_size: 64
  n_epochs: 2
  policy_kwargs: {net_arch: {pi: [8], vf: [8]}}

# The benchmark's quick set: the earlier fast settings (minibatches of 2048) over a speed range
# (observed, scaled as in "sampled").
TwoPlateWing-v0/range:
  n_envs: 128
  n_steps: 64
  batch_size: 2048
  n_epochs: 5
  learning_rate: lin_6e-4
  n_timesteps: 2400000
  policy_kwargs: {speed_scale: 2.0}

# From the accelerometers with the history input (the last 8 readings and 8 own actions,
# agents.learning.memory) and an asymmetric actor-critic: the critic also sees the true state
# and the flow speed in training (privileged, agents.learning.privileged); the actor, and so
# the deployed policy, sees the history only. The fast settings' batches.
TwoPlateWing-v0/sensors-privileged:
  env_kwargs: {observation: sensors, obs_noise: 0.01}
  history: {readings: 8, actions: 8}
  privileged: true
  policy: agents.learning.privileged.PrivilegedCriticPolicy
  policy_kwargs: {state_scale: 4.5}
  n_envs: 128
  n_steps: 64
  batch_size: 4096
  n_epochs: 5
  learning_rate: lin_6e-4
  n_timesteps: 2400000

# The same with the LQG cloned into the actor first (DAgger, agents.learning.distill), then PPO.
TwoPlateWing-v0/sensors-dagger:
  env_kwargs: {observation: sensors, obs_noise: 0.01}
  history: {readings: 8, actions: 8}
  privileged: true
  distill: {expert: lqg, iterations: 2, episodes: 256, steps: 300, epochs: 30}
  policy: agents.learning.privileged.PrivilegedCriticPolicy
  policy_kwargs: {state_scale: 4.5, net_arch: {pi: [], vf: [64, 64]}}
  n_envs: 128
  n_steps: 64
  batch_size: 4096
  n_epochs: 5
  learning_rate: lin_1e-4
  n_timesteps: 2400000
