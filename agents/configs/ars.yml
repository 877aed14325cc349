# ARS hyperparameters for flutter-env, in rl-baselines3-zoo's format (hyperparams/ars.yml).
#
# flutter-env trains it with agents.learning.ars.BatchedARS (sb3-contrib's ARS, every argument
# the same): the 2 x 64 candidates of an iteration fly 8 episodes each, all 1024 at once in the
# native vector env (n_envs must be 2 n_delta n_eval_episodes), every candidate on the same 8
# initial states, and Adam takes the steps. Its two further keys, step_decay and averaging,
# are not sb3-contrib's: without them the entry is usable by rl-zoo3 with sb3-contrib's ARS
# (which then runs these numbers in its own way):
#   python -m rl_zoo3.train --algo ars --env TwoPlateWing-v0 --gym-packages flutter_env \
#       --conf-file <this file without step_decay and averaging>
# Entries "TwoPlateWing-v0/<scenario>" are flutter-env scenarios (see configs/ppo.yml).
#
# What mattered here (README, "Learned control"; seeds 0-2 on the selection episodes): the same
# initial states for all candidates of an iteration (the return differences are then those of
# the policies), Adam, a step decaying as 1 / (1 + k / 100) (a linear decay to zero stopped the
# search early: 1.014-1.048 against 1.009-1.015), and training episodes of 300 steps (200 were
# not enough for the cost of a slow decay to show). The policy is the average of the iterates.

TwoPlateWing-v0:
  n_envs: 1024
  n_timesteps: 90000000
  policy: agents.learning.ars.ScaledLinearPolicy
  policy_kwargs:
    state_scale: 20.0
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 300}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}
  n_delta: 64
  n_eval_episodes: 8
  learning_rate: 0.05
  step_decay: 0.01
  averaging: 0.9
  delta_std: 0.02
  zero_policy: true

TwoPlateWing-v0/smoke:
  n_envs: 8
  n_timesteps: 2000
  n_delta: 2
  n_eval_episodes: 2
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 50}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}

# From the four noisy accelerometers (README, "Learned control"): a linear policy of the last 8
# readings and of its own last 8 actions (previous_action, not an rl-zoo key: the accelerometers
# carry the held torque's feedthrough, and a Kalman filter uses its last command too); smaller
# steps and perturbations than on the state, since a step that destabilizes the feedthrough loop
# costs far more here.
TwoPlateWing-v0/sensors:
  env_kwargs: {observation: sensors, obs_noise: 0.01}
  n_timesteps: 400000000
  frame_stack: 8
  previous_action: true
  policy_kwargs: {state_scale: 4.5, action_scale: 1.0}
  learning_rate: 0.005
  delta_std: 0.005

# From the accelerometers, starting from the LQG (docs/guide/learning-from-sensors.md): the history
# input (the last 8 readings, the newest first, and the last 8 own actions; agents.learning.memory),
# the LQG cloned into it by DAgger (agents.learning.distill: a linear policy of 8 readings and 8
# actions reproduces the LQG to ~1e-9, its ARX form), then the random search fine-tunes it with
# the rewards, in steps and perturbations small enough not to break the cloned filter's recursion.
TwoPlateWing-v0/sensors-dagger:
  env_kwargs: {observation: sensors, obs_noise: 0.01}
  n_timesteps: 20000000
  history: {readings: 8, actions: 8}
  distill: {expert: lqg, iterations: 2, episodes: 256, steps: 300}
  policy_kwargs: {state_scale: 4.5, action_scale: 1.0}
  learning_rate: 0.001
  step_decay: 0.01
  delta_std: 0.001

# The same with training episodes as long as the evaluation's (1000 steps): the slow estimation
# modes of the cloned filter then weigh in the training cost as they do in the stabilized share.
TwoPlateWing-v0/sensors-dagger-long:
  env_kwargs: {observation: sensors, obs_noise: 0.01}
  n_timesteps: 120000000
  history: {readings: 8, actions: 8}
  distill: {expert: lqg, iterations: 2, episodes: 256, steps: 300}
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 1000}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}
  policy_kwargs: {state_scale: 4.5, action_scale: 1.0}
  learning_rate: 0.001
  step_decay: 0.01
  delta_std: 0.001

# The `sensors` track of the benchmark (its speed range drawn per episode and observed): the same history
# input with the linear gain scheduled on the observed speed (agents.learning.schedule): one gain per node
# of the scheduled LQG's own grid (11 speeds over the range, the nearest node's gain), so that the DAgger
# clone is that LQG at every speed (to ~1e-9), then ARS fine-tunes it on 1000-step episodes. A candidate
# flies 32 episodes (16 directions), so that an iteration visits most of the 11 speed cells: with 8 (64
# directions, step 0.001) Adam's per-coordinate steps moved the gains of the unvisited cells by noise alone
# and the selection ratio rose from 1.000 to 1.130 in 16M steps; with 32 and steps of 0.0005 it fell to
# 0.997 at 6M and rose again (1.011 at 12M); with 64 (8 directions) it rose from the start. The flow speed range is the quick set's 2-4 u_f of the fig2
# wing; the benchmark sets each track's own.
TwoPlateWing-v0/sensors-scheduled:
  env_kwargs: {observation: sensors, obs_noise: 0.01, flow_speed: [0.3036, 0.6072], observe_flow_speed: true}
  n_timesteps: 6000000
  history: {readings: 8, actions: 8}
  schedule: {basis: nearest, size: 11}
  distill: {expert: lqg, iterations: 2, episodes: 256, steps: 300}
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 1000}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}
  policy_kwargs: {state_scale: 4.5, action_scale: 1.0}
  n_delta: 16
  n_eval_episodes: 32
  learning_rate: 0.0005
  step_decay: 0.01
  delta_std: 0.001

# The transient-filter LQG (the benchmark's `lqg_transient`) cloned into a policy whose gain is scheduled on the
# step in the episode as well (agents.learning.schedule's time knots, a gain per half octave of the history's
# step count; 16 readings and 16 actions): behaviour cloning on 512 of the expert's 1000-step episodes (DAgger's
# rounds diverge: the labels of the student's flight are no function of its window), then ARS. The single-speed
# sensor env; the tracks' scenarios below with the nearest-node speed schedule.
TwoPlateWing-v0/single-transient:
  env_kwargs: {observation: sensors, obs_noise: 0.01}
  n_timesteps: 6000000
  history: {readings: 16, actions: 16, clock: true}
  schedule: {basis: none, time: {knots: [0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 999]}}
  distill: {expert: lqg-transient, iterations: 0, episodes: 512, steps: 1000, ridge: 1.0e-6}
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 1000}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}
  policy_kwargs: {state_scale: 4.5, action_scale: 1.0}
  n_delta: 16
  n_eval_episodes: 32
  learning_rate: 0.0005
  step_decay: 0.01
  delta_std: 0.001

# The `realistic` track (sensors, actuator lag, rate limit and delay, drawn wings, turbulence): the same
# scheduled policy, the LQG cloned by behaviour cloning alone (iterations 0: in DAgger's later rounds the
# student flies the episodes while the expert's filter advances with its own commands, which under the drawn
# wings drift apart from the applied ones and make its labels saturate), then ARS on the track's distribution.
TwoPlateWing-v0/realistic-scheduled:
  env_kwargs: {observation: sensors, obs_noise: 0.01, actuator: {bandwidth: 20.0, rate_limit: 2.0, delay: 1},
               uncertainty: {k1: 0.2, g1: 0.2, chi: 0.1, c1: 0.5}, gust: {type: dryden, intensity: 0.01, scale: 5.0},
               flow_speed: [0.3036, 0.6072], observe_flow_speed: true}
  n_timesteps: 6000000
  history: {readings: 8, actions: 8}
  schedule: {basis: nearest, size: 11}
  distill: {expert: lqg, iterations: 0, episodes: 512, steps: 300}
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 1000}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}
  policy_kwargs: {state_scale: 4.5, action_scale: 1.0}
  n_delta: 16
  n_eval_episodes: 32
  learning_rate: 0.0005
  step_decay: 0.01
  delta_std: 0.001

# The sensor tracks' transient-filter LQG (`lqg-transient` on an env that draws its speed: the transient filter of
# the nearest of 11 designs over the range) cloned as in single-transient into the policy scheduled on the observed
# speed (the nearest of 11 nodes, as sensors-scheduled) and on the step in the episode, then ARS on the track's
# distribution; the env and the search as sensors-scheduled and realistic-scheduled. Measured (scripts/sensor_tasks.py,
# 3 seeds): ARS made the clone worse on every seed (selection ratios 21-32 and 1.16-1.28 after 4M steps, from 0.77
# and 0.92), so the runs keep the distilled start: 1.0368 and 1.0131 of the transient LQG's total cost.
TwoPlateWing-v0/sensors-transient:
  env_kwargs: {observation: sensors, obs_noise: 0.01, flow_speed: [0.3036, 0.6072], observe_flow_speed: true}
  n_timesteps: 6000000
  history: {readings: 16, actions: 16, clock: true}
  schedule: {basis: nearest, size: 11, time: {knots: [0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 999]}}
  distill: {expert: lqg-transient, iterations: 0, episodes: 512, steps: 1000, ridge: 1.0e-6}
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 1000}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}
  policy_kwargs: {state_scale: 4.5, action_scale: 1.0}
  n_delta: 16
  n_eval_episodes: 32
  learning_rate: 0.0005
  step_decay: 0.01
  delta_std: 0.001

TwoPlateWing-v0/realistic-transient:
  env_kwargs: {observation: sensors, obs_noise: 0.01, actuator: {bandwidth: 20.0, rate_limit: 2.0, delay: 1},
               uncertainty: {k1: 0.2, g1: 0.2, chi: 0.1, c1: 0.5}, gust: {type: dryden, intensity: 0.01, scale: 5.0},
               flow_speed: [0.3036, 0.6072], observe_flow_speed: true}
  n_timesteps: 6000000
  history: {readings: 16, actions: 16, clock: true}
  schedule: {basis: nearest, size: 11, time: {knots: [0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 999]}}
  distill: {expert: lqg-transient, iterations: 0, episodes: 512, steps: 1000, ridge: 1.0e-6}
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 1000}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}
  policy_kwargs: {state_scale: 4.5, action_scale: 1.0}
  n_delta: 16
  n_eval_episodes: 32
  learning_rate: 0.0005
  step_decay: 0.01
  delta_std: 0.001

# "sharp": the transient LQG with a sharper filter, cloned into a longer memory: 32 readings and 32 actions, the
# expert's filter allowing less model error (distill force_noise 1e-3, the design's 5e-3). Its clones stabilize
# every held-out episode of 5 seeds at an IQM of the total cost below the benchmark's reference, the transient LQG
# at the design's allowance (one `sensors` seed of five above it, at 1.018; scripts/sensor_tasks.py,
# docs/guide/learning-from-sensors.md). A sharper expert still (2e-4) fails on `sensors` with 16 readings (67 %
# stabilized) and with 32 (27 %); at 1e-3 the clone of 16 readings stabilizes every episode at 1.102 of the
# reference, that of 32 at 0.920 (seed 0). 48 readings cost the same as 32 on `realistic` in 2.4 times the
# seconds. The allowance is robustness given up: the sharper filter is not designed for wings or speeds beyond the
# training range. The ridge is 1e-4 (the 16-reading clones' 1e-6): at 1e-6 one seed of `sensors` failed (90 %
# stabilized, at 31 times the steady LQG's total cost and 41 times the reference's; a gain has 289 inputs, and a
# speed node's first time knots see about 46 rows, one per episode); 1e-4 stabilizes that seed at 0.926 of the
# reference, 1e-3 at 0.952.
TwoPlateWing-v0/single-sharp:
  env_kwargs: {observation: sensors, obs_noise: 0.01}
  n_timesteps: 6000000
  history: {readings: 32, actions: 32, clock: true}
  schedule: {basis: none, time: {knots: [0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 999]}}
  distill: {expert: lqg-transient, force_noise: 1.0e-3, iterations: 0, episodes: 512, steps: 1000, ridge: 1.0e-4}
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 1000}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}
  policy_kwargs: {state_scale: 4.5, action_scale: 1.0}
  n_delta: 16
  n_eval_episodes: 32
  learning_rate: 0.0005
  step_decay: 0.01
  delta_std: 0.001

TwoPlateWing-v0/sensors-sharp:
  env_kwargs: {observation: sensors, obs_noise: 0.01, flow_speed: [0.3036, 0.6072], observe_flow_speed: true}
  n_timesteps: 6000000
  history: {readings: 32, actions: 32, clock: true}
  schedule: {basis: nearest, size: 11, time: {knots: [0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 999]}}
  distill: {expert: lqg-transient, force_noise: 1.0e-3, iterations: 0, episodes: 512, steps: 1000, ridge: 1.0e-4}
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 1000}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}
  policy_kwargs: {state_scale: 4.5, action_scale: 1.0}
  n_delta: 16
  n_eval_episodes: 32
  learning_rate: 0.0005
  step_decay: 0.01
  delta_std: 0.001

TwoPlateWing-v0/realistic-sharp:
  env_kwargs: {observation: sensors, obs_noise: 0.01, actuator: {bandwidth: 20.0, rate_limit: 2.0, delay: 1},
               uncertainty: {k1: 0.2, g1: 0.2, chi: 0.1, c1: 0.5}, gust: {type: dryden, intensity: 0.01, scale: 5.0},
               flow_speed: [0.3036, 0.6072], observe_flow_speed: true}
  n_timesteps: 6000000
  history: {readings: 32, actions: 32, clock: true}
  schedule: {basis: nearest, size: 11, time: {knots: [0, 1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 999]}}
  distill: {expert: lqg-transient, force_noise: 1.0e-3, iterations: 0, episodes: 512, steps: 1000, ridge: 1.0e-4}
  env_wrapper:
    - gymnasium.wrappers.TimeLimit: {max_episode_steps: 1000}
    - agents.learning.wrappers.FailurePenalty: {per_step: 0.1}
  policy_kwargs: {state_scale: 4.5, action_scale: 1.0}
  n_delta: 16
  n_eval_episodes: 32
  learning_rate: 0.0005
  step_decay: 0.01
  delta_std: 0.001

# A recurrent policy from the accelerometers (agents.learning.recurrent): a GRU of 16 over the current reading
# and its own previous action (Ni et al. 2022's recurrent actor), with a linear read-out of the GRU's state and of
# its input, run in numpy for every candidate of an iteration at once. The random search perturbs its ~1250
# parameters (against the 64 of the linear history policy), from the recurrent weights PyTorch draws (the zero
# policy: zero read-out); steps and perturbations as for the linear policy from the sensors.
TwoPlateWing-v0/sensors-gru:
  env_kwargs: {observation: sensors, obs_noise: 0.01}
  n_envs: 512
  n_timesteps: 60000000
  policy: agents.learning.recurrent.GRUPolicy
  policy_kwargs: {hidden: 16, state_scale: 4.5, action_scale: 1.0}
  n_delta: 32
  learning_rate: 0.005
  delta_std: 0.005
