# RecurrentPPO (sb3-contrib) hyperparameters for flutter-env, in rl-baselines3-zoo's format
# (hyperparams/ppo_lstm.yml; rl-zoo3's algorithm "ppo_lstm").
#
# The TwoPlateWing-v0 entry is usable by rl-zoo3 as it is:
#   python -m rl_zoo3.train --algo ppo_lstm --env TwoPlateWing-v0 --gym-packages flutter_env \
#       --conf-file configs/ppo_lstm.yml
# Entries "TwoPlateWing-v0/<scenario>" are flutter-env scenarios (see configs/ppo.yml).
#
# A recurrent policy is for the partial observations: with observation='sensors' (the four
# default accelerometers, noisy) a memoryless policy cannot estimate the state, and the
# LSTM takes the place of the LQG's Kalman filter. The observation is scaled by fixed
# factors (agents.learning.policies.ScaledObservation) as for the other algorithms.

TwoPlateWing-v0:
  n_envs: 32
  n_timesteps: 800000
  policy: MlpLstmPolicy
  policy_kwargs:
    net_arch: {pi: [64], vf: [64]}
    lstm_hidden_size: 64
    log_std_init: -3.0
    features_extractor_class: agents.learning.policies.ScaledObservation
    features_extractor_kwargs: {state_scale: 20.0}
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

# The default accelerometers with noise: what the LSTM is for (against LQG on the same episodes).
TwoPlateWing-v0/sensors:
  env_kwargs: {observation: sensors, obs_noise: 0.01}
  policy_kwargs:
    features_extractor_kwargs: {state_scale: 3.0}

TwoPlateWing-v0/smoke:
  n_envs: 4
  n_timesteps: 512
  n_steps: 64
  batch_size: 64
  n_epochs: 2
  policy_kwargs: {net_arch: {pi: [8], vf: [8]}, lstm_hidden_size: 8}
