# flutter-env benchmark sets: `flutter-env benchmark --set quick` (the default) or `--set full`.
#
# A scenario is one combination of preset x flow speed x torque limit x initial-state
# scale x gust. Flow speeds are multiples of the preset's open-loop flutter speed u_f
# (computed by the eigen-analysis). Every controller sees the same seeded episodes.
#
# Controllers: open loop (zero torque); fixed-gain LQR designed at `lqr_design_factor`
# u_f; gain-scheduled LQR (designed on a grid of speeds that includes every scenario
# speed, so it is the exact LQR there: it is the J_LQR of the cost ratio); PPO,
# trained once per preset on the nominal env with the flow speed drawn from the
# scenario range (observed), or loaded with --ppo-run.

quick:
  presets: [fig2]
  speed_factors: [1.5, 2.0, 4.0, 6.0]
  max_torques: [10.0, 0.2, 0.05]     # generous (LQR never saturates), nominal, tight
  init_scales: [0.05, 0.2]
  gusts:
    - null
    - {type: dryden, intensity: 0.01, scale: 5.0}
  episodes: 50
  seed: 2000000
  lqr_design_factor: 2.0
  schedule_points: 21
  ppo:
    config: configs/ppo.yml
    env: TwoPlateWing-v0
    scenario: sampled
    timesteps: 3000000
    seed: 0
    train_env: {max_torque: 0.2, init_scale: 0.05}

full:
  presets: [fig2, fig3]
  speed_factors: [1.5, 2.0, 3.0, 4.0, 5.0, 6.0]
  max_torques: [10.0, 0.2, 0.1, 0.05, 0.02]
  init_scales: [0.05, 0.2]
  gusts:
    - null
    - {type: dryden, intensity: 0.01, scale: 5.0}
    - {type: 1-cosine, amplitude: [-0.05, 0.05], start: [5.0, 20.0], length: 5.0}
  episodes: 100
  seed: 2000000
  lqr_design_factor: 2.0
  schedule_points: 41
  ppo:
    config: configs/ppo.yml
    env: TwoPlateWing-v0
    scenario: sampled
    timesteps: 5000000
    seed: 0
    train_env: {max_torque: 0.2, init_scale: 0.05}
