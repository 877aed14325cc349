# flutter-env benchmark: `flutter-env benchmark --set quick` (the default, `make benchmark`) or `--set full`.
#
# A track is one problem: the env keywords that differ from the default env (`env`; `eval_env`:
# what only the evaluation sees) and a grid of scenarios. Flow speeds are multiples of the
# track's own open-loop flutter speed u_f (computed by the eigen-analysis, with the track's lift
# law). Every controller runs the same seeded episodes of a scenario (seeds seed + i).
#
# Controllers: open_loop (zero torque); lqr_fixed (LQR designed at lqr_design_factor u_f, the set's
# or the track's own, used at every speed); lqr (designed at the scenario's speed: exact there);
# lqg (Kalman filter + LQR on the augmented plant, the steady filter); lqg_transient (the same with
# the time-varying Kalman gains from the initial distribution: the optimal linear estimator over an
# episode); mpc (constrained, OSQP, LQR terminal cost); hinf (output-feedback H-infinity); ppo, sac,
# td3, ppo_lstm, ars (trained per track and seed on the track's plant over its speed range, the
# speed observed; ars's linear policy does not use the speed: one gain for all, except where a
# track's learning entry says otherwise: on the quick set's sensor tracks ars is the scheduled LQG
# cloned into a linear policy of the last 8 readings and actions whose gain is scheduled on the
# observed speed, then fine-tuned by ARS; configs/ars.yml, sensors-scheduled and realistic-scheduled).
# Classical controllers are designed on the nominal model.
# A controller that cannot be designed for a track (e.g. LQR without the state) is "n/a" there.
# Each track's reference is the best classical controller on it (lowest total cost among those
# that stabilize every episode), chosen by the run.
#
# Splits: a track trains (learned) and designs (classical) on its grid's speed range and its `env`'s
# wings; `test_split` (in a set for its tracks, or in a track, which overrides the set's) names the
# scenarios beyond them: `speed_factors` outside the grid's range, `spread_scale` (the track's wing
# spreads times it; a track that draws no wing keeps its nominal one) and `env` (keywords of the
# test split only). The classical designs of a test-split scenario are made at the nearest training
# speed; the report puts each controller's test-split figures beside its training-split ones.

tracks:
  ideal:
    description: the full state of the exactly known linear plant (LQR is optimal by construction)
    env: {}
  sensors:
    description: four accelerometers with measurement noise instead of the state
    env: {observation: sensors, obs_noise: 0.01}
  actuator:
    description: first-order actuator lag, a rate limit and one step of delay
    env: {actuator: {bandwidth: 20.0, rate_limit: 2.0, delay: 1}}
  uncertain:
    description: the wing drawn per episode; a wider distribution and an air-data bias at evaluation
    env: {uncertainty: {k1: 0.2, g1: 0.2, chi: 0.1, c1: 0.5}, flow_speed_bias: 0.02}
    eval_env: {uncertainty: {k1: 0.3, g1: 0.3, chi: 0.15, c1: 0.7}, flow_speed_bias: 0.05}
  gust:
    description: Dryden turbulence (scored also as load alleviation)
    env: {gust: {type: dryden, intensity: 0.02, scale: 5.0}}
  coupled:
    description: the physically signed lift law, whose flutter is the coupled bending-torsion mode
    env: {aero: quasi-steady}
    grid: {speed_factors: [1.01, 1.03, 1.06]}
    lqr_design_factor: 1.01   # its divergence is at 1.025 u_f: the set's 2 u_f would design beyond it
    test_split: {speed_factors: [1.1, 1.15]}
  realistic:
    description: sensors, actuator dynamics, uncertainty and turbulence together
    env: {observation: sensors, obs_noise: 0.01, actuator: {bandwidth: 20.0, rate_limit: 2.0, delay: 1},
          uncertainty: {k1: 0.2, g1: 0.2, chi: 0.1, c1: 0.5}, gust: {type: dryden, intensity: 0.01, scale: 5.0}}
  unsteady:
    description: the actuator, wings and turbulence of realistic on the wing with unsteady lift (Wagner's function, lag states), its accelerometers and two root strain gauges
    # fig2 with the physically signed lift: its divergence (2.83) comes before its flutter (u_f = 3.03), and
    # the accelerometers do not see a static deflection (above about 3.5 the divergent mode is undetectable
    # from them: no output feedback of them alone stabilizes it); the strain gauges at the bending springs
    # (phi1, phi2) measure it, as a wind-tunnel model's root gauges do
    env: {aero: unsteady, observation: sensors, obs_noise: 0.01,
          sensors: [{type: accel, plate: 1, x: -0.25, y: 1.0}, {type: accel, plate: 1, x: 0.25, y: 1.0},
                    {type: accel, plate: 2, x: -0.25, y: 1.0}, {type: accel, plate: 2, x: 0.25, y: 1.0},
                    {type: angle, dof: phi1}, {type: angle, dof: phi2}],
          actuator: {bandwidth: 20.0, rate_limit: 2.0, delay: 1},
          uncertainty: {k1: 0.2, g1: 0.2, chi: 0.1, c1: 0.5}, gust: {type: dryden, intensity: 0.01, scale: 5.0}}
    grid: {speed_factors: [1.0, 1.2, 1.4]}
    lqr_design_factor: 1.2
    test_split: {speed_factors: [1.6], spread_scale: 2.0}
  nonlinear:
    description: the unlinearized wing with a stalling lift curve (a limit cycle above u_f), large disturbances
    env: {dynamics: nonlinear, lift: stall, stall_angle: 0.1}
    grid: {speed_factors: [1.5, 3.0], init_scales: [0.3]}
    test_split: {speed_factors: [4.0]}

sets:
  quick:
    tracks: [ideal, sensors, realistic]
    controllers: [open_loop, lqr_fixed, lqr, lqg, lqg_transient, mpc, hinf, ppo, sac, ars]
    seeds: [0]
    episodes: 50
    grid: {speed_factors: [2.0, 3.0, 4.0], max_torques: [0.2], init_scales: [0.05]}
    test_split: {speed_factors: [5.0, 6.0], spread_scale: 2.0}
    learning:   # make benchmark from a fresh clone on 2 cores: its wall time is in docs/guide/benchmark.md
      ppo: {scenario: range, timesteps: 1200000}
      sac:
        timesteps: 100000
        tracks:   # from the current readings alone SAC stabilizes almost no episode of the sensor tracks (it has no
          # memory to estimate the state with: 0 and 0.7 % at 100k steps, 25-93 times the reference's cost); half
          # the steps there
          sensors: {timesteps: 50000}
          realistic: {timesteps: 50000}
      ars:
        timesteps: 60000000
        tracks:   # a track's own scenario and budget (learning.<algo>.tracks.<track>)
          # the sharper transient LQG cloned into the speed- and time-scheduled history policy of 32 readings
          # (configs/ars.yml); ARS's steps after the clone made the 16-reading clones worse on every seed
          # measured, so 1M steps, which the selection (an evaluation every 4M steps) does not see: the
          # run's best model, and so its row, is the clone
          sensors: {scenario: sensors-sharp, timesteps: 1000000}
          realistic: {scenario: realistic-sharp, timesteps: 1000000}
  classical:   # the tracks the quick set leaves out, classical controllers only (about 4 minutes)
    tracks: [actuator, uncertain, gust, coupled, nonlinear]
    controllers: [open_loop, lqr_fixed, lqr, lqg, lqg_transient, mpc, hinf]
    seeds: [0]
    episodes: 50
    grid: {speed_factors: [2.0, 3.0, 4.0], max_torques: [0.2], init_scales: [0.05]}
    test_split: {speed_factors: [5.0, 6.0], spread_scale: 2.0}
  learned-nonlinear:   # the nonlinear track with the linear designs, MPC and PPO (about 5 minutes)
    tracks: [nonlinear]
    controllers: [open_loop, lqr_fixed, lqr, mpc, ppo]
    seeds: [0]
    episodes: 50
    grid: {speed_factors: [1.5, 3.0], max_torques: [0.2], init_scales: [0.3]}
    learning:
      ppo: {scenario: range, timesteps: 1200000}
  unsteady:   # the unsteady track at quick size: every classical controller, PPO and the scheduled ARS
    tracks: [unsteady]
    controllers: [open_loop, lqr_fixed, lqr, lqg, lqg_transient, mpc, hinf, ppo, ars]
    seeds: [0]
    episodes: 50
    grid: {speed_factors: [2.0, 3.0, 4.0], max_torques: [0.2], init_scales: [0.05]}
    learning:
      ppo: {scenario: range, timesteps: 1200000}
      ars:
        tracks:
          unsteady: {scenario: realistic-scheduled, timesteps: 6000000}
  full:
    # Five seeds of every learned algorithm of the set on every track, 200 episodes per cell. The budgets are
    # where the learning curves flatten (docs/benchmark/curves.png, scripts/learning_curves.py: PPO within 2 % of
    # its best from 0.85-1.1M of 1.2M steps, ARS from 24-56M of 60M; the cloned sensor-track ARS at its clone),
    # per track below where the curve flattens early; the other tracks (and ideal, sensors and realistic, whose PPO
    # curve was not measured) at the base budgets, PPO 1.2M and ARS 60M steps.
    # Left out, and why: SAC and TD3 (at 100k steps, about 170 s a training, SAC ends at 2.1-51 times its
    # selection reference, still falling on actuator, gust and uncertain; at 400k steps its 45 trainings
    # alone take about 4 hours of the 2 cores, TD3's as long); ppo_lstm (sb3-contrib's RecurrentPPO, 600 env-steps/s: 1M steps
    # are 28 minutes a training; the memory the sensor tracks need is the history and the scheduled clone of ARS);
    # torque limits and initial scales beyond the quick grid's. Estimated wall time on 2 cores with --workers 2,
    # from one seed of each training (scripts/learning_curves.py) and the cells' times: the 90 trainings (PPO
    # 100-340 s, ARS 60-340 s) about 1.8 h, the cells (MPC 12-140 s per 50 episodes, the others a few seconds)
    # about 1-1.5 h: 3-3.5 h in all. Run to the end from a fresh clone (make benchmark-full): 2 h 48 min, the
    # trainings 2 h 07 min of it (docs/benchmark/full/, the wall time in docs/guide/benchmark.md).
    tracks: [ideal, sensors, actuator, uncertain, gust, coupled, realistic, unsteady, nonlinear]
    controllers: [open_loop, lqr_fixed, lqr, lqg, lqg_transient, mpc, hinf, ppo, ars]
    seeds: [0, 1, 2, 3, 4]
    episodes: 200
    grid: {speed_factors: [2.0, 3.0, 4.0], max_torques: [0.2], init_scales: [0.05]}
    test_split: {speed_factors: [5.0, 6.0], spread_scale: 2.0}
    learning:
      ppo:
        scenario: range
        timesteps: 1200000
        tracks:   # the next 0.1M at least 9 % above where the curve flattens (within 2 % of its best)
          actuator: {timesteps: 1000000}
          coupled: {timesteps: 1000000}
          nonlinear: {timesteps: 1000000}
          unsteady: {timesteps: 1000000}
      ars:
        timesteps: 60000000
        tracks:   # the next 4M at least 9 % above it; the sensor tracks' clones with 1M steps of search after them
          coupled: {timesteps: 28000000}
          gust: {timesteps: 40000000}
          nonlinear: {timesteps: 48000000}
          uncertain: {timesteps: 44000000}
          sensors: {scenario: sensors-transient, timesteps: 1000000}
          realistic: {scenario: realistic-transient, timesteps: 1000000}
          unsteady: {scenario: realistic-scheduled, timesteps: 6000000}
