"""LQG, MPC and H-infinity on the environment's own model; margins, boundaries and stability under spreads."""

from __future__ import annotations

import argparse
import json

import control
import gymnasium as gym
import numpy as np
import pytest

from agents.closed_loop import closed_loop_speeds
from agents.controllers import HinfController, LQGController, LQRController, MPCController, ScheduledLQRController
from agents.controllers.commands import add_commands
from agents.controllers.hinf import bilinear_to_continuous
from agents.controllers.margins import (
    _input_loop,
    closed_loop_boundary,
    closed_loop_matrix,
    linear_feedback,
    loop_margins,
    margins,
    stability_probability,
)
from agents.evaluation import episode_metrics, rollout
from flutter_env import commands
from flutter_env.errors import ControlDesignError, InvalidParameterError
from flutter_env.params import PRESETS
from flutter_env.vector_env import TwoPlateWingVectorEnv

U_F = 0.15175129041344923  # fig2's open-loop flutter speed
SENSORS = {"observation": "sensors", "obs_noise": 0.01}


def _episode_actions(env: gym.Env, controller, seed: int) -> np.ndarray:
    if hasattr(controller, "reset"):
        controller.reset()
    obs, _ = env.reset(seed=seed)
    out, done = [], False
    while not done:
        action, _ = controller.predict(obs)
        out.append(action)
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    return np.array(out)


# ----------------------------------------------------------------------------------------------
# LQG
# ----------------------------------------------------------------------------------------------


def test_lqg_with_the_whole_state_and_no_noise_is_the_lqr() -> None:
    env = gym.make("TwoPlateWing-v0")
    lqr, lqg = LQRController.from_env(env), LQGController.from_env(env)
    np.testing.assert_array_equal(lqg.K, lqr.K)
    np.testing.assert_allclose(lqg.kalman.M, np.eye(8), atol=1e-10)
    a_lqr, a_lqg = _episode_actions(env, lqr, 3), _episode_actions(env, lqg, 3)
    assert a_lqr.shape == (1000, 4) and np.abs(a_lqr).max() > 0.1  # a real episode (it even saturates)
    np.testing.assert_allclose(a_lqg, a_lqr, rtol=0, atol=1e-9)
    # the separation principle: the loop's eigenvalues are the regulator's and the estimator's
    fb = lqg.state_space()
    from agents.controllers.margins import closed_loop_matrix

    ev = np.linalg.eigvals(closed_loop_matrix(env.unwrapped.linear_model(), fb))
    both = np.concatenate([lqg.regulator_eigenvalues, lqg.estimator_eigenvalues])
    np.testing.assert_allclose(np.sort(np.abs(ev)), np.sort(np.abs(both)), atol=1e-7)


def test_scheduled_lqg_uses_the_design_nearest_the_observed_speed_and_is_the_reference() -> None:
    from agents.controllers import ScheduledLQGController
    from agents.evaluation import reference_controller, stabilized_episodes

    kwargs = {**SENSORS, "flow_speed": (0.3, 0.6)}
    env = gym.make("TwoPlateWing-v0", **kwargs)
    scheduled = ScheduledLQGController.from_env(env, speeds=[0.3, 0.45, 0.6])
    np.testing.assert_array_equal(
        scheduled.design_index(np.array([[0.0] * 4 + [0.31], [0.0] * 4 + [0.5], [0.0] * 4 + [0.9]])), [0, 1, 2]
    )
    fixed = LQGController.from_env(env, flow_speed=0.45)
    runs = []
    for controller in (scheduled, fixed):
        controller.reset()
        obs, _ = env.reset(seed=3, options={"flow_speed": 0.45})
        actions, done = [], False
        while not done:
            action, _ = controller.predict(obs, episode_start=not actions)
            actions.append(action)
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
        runs.append(np.array(actions))
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-6)
    name, reference = reference_controller(kwargs)
    assert name == "scheduled LQG" and isinstance(reference, ScheduledLQGController)
    batch = rollout(reference, episodes=8, seed=0, env_kwargs=kwargs)
    assert len(np.unique(np.round(batch.flow_speed, 6))) > 1
    # from accelerometers even the exact-speed LQG leaves an episode above a tenth of its start now and then
    assert not batch.terminated.any() and stabilized_episodes(batch).mean() >= 0.75
    with pytest.raises(ValueError, match="observe_flow_speed"):
        ScheduledLQGController.from_env(gym.make("TwoPlateWing-v0", **kwargs, observe_flow_speed=False), speeds=3)
    with pytest.raises(ValueError, match="speeds"):
        ScheduledLQGController.from_env(env, speeds=1)


@pytest.mark.slow
def test_the_transient_scheduled_lqg_is_the_transient_lqg_of_its_design_in_each_episode() -> None:
    """At a design speed the transient scheduled LQG acts as that speed's transient LQG, its gains indexed by the
    steps since each episode started (two episodes in a row, the second restarted by ``episode_start``)."""
    from agents.controllers import ScheduledLQGController

    kwargs = {**SENSORS, "flow_speed": (0.3, 0.6)}
    env = gym.make("TwoPlateWing-v0", **kwargs, max_episode_steps=40)
    scheduled = ScheduledLQGController.from_env(env, speeds=[0.3, 0.6], transient=True)
    fixed = LQGController.from_env(env, flow_speed=0.6, transient=True)
    steady = ScheduledLQGController.from_env(env, speeds=[0.3, 0.6])
    runs = []
    for controller in (scheduled, fixed, steady):
        controller.reset()
        actions = []
        for seed in (3, 4):
            obs, _ = env.reset(seed=seed, options={"flow_speed": 0.6})
            first, done = True, False
            while not done:
                action, _ = controller.predict(obs, episode_start=first)
                first = False
                actions.append(action)
                obs, _, terminated, truncated, _ = env.step(action)
                done = terminated or truncated
        runs.append(np.array(actions))
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-6)
    assert np.abs(runs[0] - runs[2]).max() > 1e-3  # (not the steady filter's)


@pytest.mark.parametrize("transient", [False, True])
def test_lqg_mean_cost_agrees_with_the_riccati_and_filter_prediction(transient: bool) -> None:
    """Accelerometers with noise and Dryden turbulence, unsaturated: 300 seeded episodes of 1000 steps.

    Predicted: the exact expected cost of the linear loop over the episode from the initial distribution
    (``LQGController.expected_cost``); its Riccati form tr(P X0) - tr(P X_T) + T tr(P W) + sum tr(K'SK Z_k)
    agrees with the covariance propagation, and the propagation's late steps cost the stationary
    tr(P W) + tr(K'SK Z_inf).
    """
    kw = {**SENSORS, "gust": {"type": "dryden", "intensity": 0.01, "scale": 5.0}, "max_torque": 1e3}
    lqg = LQGController.from_env(TwoPlateWingVectorEnv(1, **kw), transient=transient)
    terms = lqg.cost_terms()
    assert terms["riccati_total"] == pytest.approx(terms["total"], rel=1e-9)
    assert terms["process"] > 0 and terms["estimation"] > terms["initial"] > 0
    late = lqg.cost_terms(steps=3000)["total"] - lqg.cost_terms(steps=2000)["total"]
    assert late / 1000 == pytest.approx(terms["stationary_per_step"], rel=1e-3)
    lqg.reset()
    batch = rollout(lqg, episodes=300, seed=0, env_kwargs=kw, check_free_motion=False)
    assert not batch.terminated.any() and np.all(batch.steps == 1000)
    assert np.nanmax(np.abs(batch.torques)) < 1e-2 * 1e3  # far from the limit: the linear loop
    J = batch.cost
    se = J.std(ddof=1) / np.sqrt(J.size)
    assert abs(J.mean() - terms["total"]) < 4 * se, (J.mean(), terms["total"], se)
    # the prediction is sharp enough to fail: without the estimation part it is far off
    assert abs(J.mean() - (terms["total"] - terms["estimation"])) > 10 * se


def test_transient_kalman_gains_start_from_the_initial_distribution_and_end_at_the_steady_gain() -> None:
    env = gym.make("TwoPlateWing-v0", **SENSORS)
    steady = LQGController.from_env(env)
    lqg = LQGController.from_env(env, transient=True)
    kd, am = lqg.kalman, lqg.model
    assert steady.kalman.gains is None and kd.gains is not None and len(kd.gains) > 100
    M0 = np.linalg.solve(am.C @ am.X0 @ am.C.T + kd.V, am.C @ am.X0).T  # P_0 = X0: the first update
    np.testing.assert_allclose(kd.gains[0], M0, rtol=1e-10, atol=1e-14)
    assert np.abs(kd.gains[-1] - kd.M).max() <= 1e-8 * np.abs(kd.M).max()
    assert np.abs(kd.gains[0] - kd.M).max() > 10 * np.abs(kd.gains[-1] - kd.M).max()
    np.testing.assert_array_equal(kd.gain(len(kd.gains) + 5), kd.M)
    # each row uses the gain of its own step: row 1 restarts at step 3 and repeats row 0's updates
    obs = env.reset(seed=0)[0]
    Y = np.stack([obs, obs])
    zh = np.zeros((2, am.n_states))
    for k in range(6):
        starts = np.array([k == 0, k in (0, 3)])
        lqg.predict(Y, episode_start=starts)
        for r in range(2):
            kr = k if r == 0 else (k if k < 3 else k - 3)
            prior = np.zeros(am.n_states) if starts[r] else zh[r]
            post = prior + kd.gain(kr) @ (Y[r, : am.C.shape[0]] - am.C @ prior)
            np.testing.assert_allclose(lqg.estimate[r], post, rtol=1e-12, atol=1e-15)
            torque = np.clip(-(lqg.K @ post) / lqg.max_torque, -1, 1).astype(np.float32) * lqg.max_torque
            zh[r] = am.A @ post + am.B @ torque
    # the CLI reports it
    parser = argparse.ArgumentParser()
    add_commands(parser.add_subparsers())
    args = parser.parse_args(["lqg", "--observation", "sensors", "--obs-noise", "0.01", "--transient", "--json"])
    assert args.transient


def test_lqg_keeps_one_filter_per_row_and_episode_start_restarts_it() -> None:
    env = gym.make("TwoPlateWing-v0", **SENSORS)
    lqg = LQGController.from_env(env)
    assert lqg.estimate is None
    obs0, _ = env.reset(seed=0)
    obs1, _ = env.reset(seed=1)
    batch = np.stack([obs0, obs1])
    for _ in range(5):
        a, _ = lqg.predict(batch)
    assert a.shape == (2, 4) and lqg.estimate.shape == (2, 12)
    fresh = LQGController.from_env(env)
    single, _ = fresh.predict(obs0)
    assert single.shape == (4,) and fresh.estimate.shape == (12,)
    # row 0 restarts: it acts as a fresh filter on that observation; row 1 goes on
    before = lqg.rows.prior[1].copy()
    a, _ = lqg.predict(batch, episode_start=np.array([True, False]))
    np.testing.assert_allclose(a[0], single, atol=1e-7)
    np.testing.assert_allclose(lqg.estimate[0], fresh.estimate, atol=1e-12)
    assert not np.allclose(before, 0.0)
    again = LQGController.from_env(env)
    again.predict(obs1)
    assert not np.allclose(lqg.estimate[1], again.estimate)  # not restarted
    lqg.reset()
    assert lqg.estimate is None
    np.testing.assert_allclose(lqg.predict(obs0)[0], single, atol=1e-7)
    with pytest.raises(ValueError, match=r"episode_start must be None, a bool or \(2,\) bools"):
        lqg.predict(batch, episode_start=np.array([True, False, True]))
    with pytest.raises(ValueError, match=r"observation must have shape \(4,\) or \(n_envs, 4\)"):
        lqg.predict(np.zeros(8))


@pytest.mark.slow
def test_sb3_evaluate_policy_restarts_the_filter_each_episode() -> None:
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    kw = {**SENSORS, "max_episode_steps": 40}
    vec = make_vec_env("TwoPlateWing-v0", n_envs=1, seed=7, env_kwargs=kw)
    lqg = LQGController.from_env(vec)
    returns, _ = evaluate_policy(lqg, vec, n_eval_episodes=3, deterministic=True, return_episode_rewards=True)

    def manual(restart: bool) -> list[float]:
        env = gym.make("TwoPlateWing-v0", **kw)
        lqg.reset()
        out = []
        for ep in range(3):
            if restart:
                lqg.reset()
            obs, _ = env.reset(seed=7 if ep == 0 else None)
            total, done = 0.0, False
            while not done:
                obs, r, terminated, truncated, _ = env.step(lqg.predict(obs)[0])
                total += r
                done = terminated or truncated
            out.append(total)
        return out

    # SB3's Monitor rounds episode returns to 6 decimals
    np.testing.assert_allclose(returns, manual(restart=True), rtol=0, atol=1e-6)
    assert np.abs(np.array(returns) - manual(restart=False)).max() > 1e-5  # a carried-over filter would show


def test_lqg_with_the_native_vector_env_restarts_rows_after_autoreset() -> None:
    """NEXT_STEP autoreset: rows reset by a step are restarted at the next predict (module docstring)."""
    kw = {**SENSORS, "max_episode_steps": 15}
    envs = TwoPlateWingVectorEnv(2, **kw)
    lqg = LQGController.from_env(envs)
    obs, _ = envs.reset(seed=0)
    ended = np.zeros(2, dtype=bool)
    restarted = np.ones(2, dtype=bool)
    first_obs_of_second_episode = None
    for t in range(17):
        if t == 16:
            first_obs_of_second_episode = obs.copy()
            est_in = lqg.predict(obs, episode_start=restarted)[0]
            break
        action, _ = lqg.predict(obs, episode_start=restarted)
        obs, _, terminated, truncated, _ = envs.step(action)
        restarted, ended = ended, terminated | truncated
    assert restarted.all()  # the step before reset both rows
    fresh = LQGController.from_env(envs)
    np.testing.assert_allclose(est_in, fresh.predict(first_obs_of_second_episode)[0], atol=1e-7)


# ----------------------------------------------------------------------------------------------
# MPC
# ----------------------------------------------------------------------------------------------


def _compare_on_vector_env(kw: dict, a, b, steps: int, n: int = 8, seed: int = 0) -> float:
    """Largest difference of the two controllers' actions on the observations of ``a``'s own episodes."""
    envs = TwoPlateWingVectorEnv(n, **kw)
    obs, _ = envs.reset(seed=seed)
    worst = 0.0
    for _ in range(steps):
        act_a, _ = a.predict(obs)
        act_b, _ = b.predict(obs)
        worst = max(worst, float(np.abs(act_a - act_b).max()))
        obs, *_ = envs.step(act_a)
    return worst


def test_mpc_with_a_generous_limit_is_the_lqr() -> None:
    kw = {"max_torque": 10.0, "init_scale": 0.1}
    lqr = LQRController.from_env(TwoPlateWingVectorEnv(1, **kw))
    mpc = MPCController.from_env(TwoPlateWingVectorEnv(1, **kw), horizon=20)
    assert _compare_on_vector_env(kw, mpc, lqr, 300) <= 1e-6
    assert mpc.stats["steps"] == 2400 and mpc.stats["fallback"] == 0
    # OSQP at every step: the same actions to its tolerance
    forced = MPCController.from_env(TwoPlateWingVectorEnv(1, **kw), horizon=20, shortcut=False)
    assert _compare_on_vector_env(kw, forced, lqr, 100, n=2) <= 2e-5
    assert forced.stats["solved"] == 200


def test_mpc_respects_the_torque_and_rate_bounds_where_lqr_does_not() -> None:
    kw = {"max_torque": 0.05, "init_scale": 0.2, "actuator": {"rate_limit": 0.1}}
    envs = TwoPlateWingVectorEnv(4, **kw)
    mpc = MPCController.from_env(envs, horizon=20)
    lqr = LQRController.from_env(TwoPlateWingVectorEnv(1, **{**kw, "actuator": None}))
    step = 0.1 * envs.config.dt
    for controller in (mpc, lqr):
        obs, _ = envs.reset(seed=1)
        prev = np.zeros((4, 4))
        moves = []
        for _ in range(60):
            action, _ = controller.predict(obs)
            assert np.abs(action).max() <= 1.0
            cmd = action.astype(float) * envs.config.max_torque
            moves.append(np.abs(cmd - prev).max())
            prev = cmd
            obs, *_ = envs.step(action)
        controller.max_move = max(moves)
    assert mpc.max_move <= step * (1 + 1e-3) + 1e-5 * 0.05
    assert lqr.max_move > 3 * step
    assert mpc.stats["solved"] > 0 and mpc.stats["fallback"] == 0


@pytest.mark.slow
def test_mpc_stabilizes_at_least_as_many_saturated_episodes_as_lqr_at_no_higher_cost() -> None:
    kw = {"flow_speed": 6 * U_F, "max_torque": 0.05, "init_scale": 0.2}
    lqr = LQRController.from_env(TwoPlateWingVectorEnv(1, **kw))
    mpc = MPCController.from_env(TwoPlateWingVectorEnv(1, **kw), horizon=20)
    m_lqr = episode_metrics(rollout(lqr, episodes=24, seed=2_000_000, env_kwargs=kw))
    m_mpc = episode_metrics(rollout(mpc, episodes=24, seed=2_000_000, env_kwargs=kw))
    assert m_lqr["stabilized_rate"] < 1.0  # the scenario saturates the LQR
    assert m_mpc["stabilized_rate"] >= m_lqr["stabilized_rate"]
    assert m_mpc["mean_cost"] <= m_lqr["mean_cost"]
    assert mpc.stats["solved"] > 0 and mpc.stats["fallback"] == 0


def test_mpc_with_sensors_uses_the_kalman_filter_and_restarts_rows() -> None:
    kw = {**SENSORS, "max_torque": 0.05, "init_scale": 0.2}
    env = gym.make("TwoPlateWing-v0", **kw)
    mpc = MPCController.from_env(env, horizon=10)
    assert mpc.estimator == "kalman" and mpc.lqg is not None
    lqg = LQGController.from_env(env)
    np.testing.assert_array_equal(mpc.K, lqg.K)
    obs, _ = env.reset(seed=0)
    first, _ = mpc.predict(obs)
    for _ in range(10):
        obs, *_ = env.step(mpc.predict(obs)[0])
    assert mpc.stats["solved"] > 0  # the limit binds
    assert mpc.estimate.shape == (12,)
    obs0, _ = env.reset(seed=0)
    again, _ = mpc.predict(obs0, episode_start=np.array([True]))
    np.testing.assert_allclose(again, first, atol=1e-6)
    mpc.reset()
    np.testing.assert_allclose(mpc.predict(obs0)[0], first, atol=1e-6)


def test_mpc_falls_back_to_the_clipped_lqr_when_osqp_does_not_converge() -> None:
    kw = {"max_torque": 0.05, "init_scale": 0.2}
    env = gym.make("TwoPlateWing-v0", **kw)
    mpc = MPCController.from_env(env, horizon=20, max_iter=1, eps=1e-12)
    lqr = LQRController.from_env(env)
    obs, _ = env.reset(seed=0)
    action, _ = mpc.predict(obs)
    assert mpc.stats["fallback"] == 1
    np.testing.assert_allclose(action, lqr.predict(obs)[0], atol=1e-7)


# ----------------------------------------------------------------------------------------------
# H-infinity
# ----------------------------------------------------------------------------------------------


def test_bilinear_transform_keeps_the_frequency_response() -> None:
    m = gym.make("TwoPlateWing-v0", **SENSORS).unwrapped.linear_model()
    A, B, C, D = m.discrete.Ad, m.discrete.Bd, m.C, np.zeros((4, 4))
    Ac, Bc, Cc, Dc = bilinear_to_continuous(A, B, C, D, m.dt)
    for w in (0.01, 0.3, 3.0, 20.0):
        z = np.exp(1j * w * m.dt)
        s = 2 / m.dt * (z - 1) / (z + 1)
        Gd = C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B)
        Gc = Cc @ np.linalg.solve(s * np.eye(A.shape[0]) - Ac, Bc) + Dc
        np.testing.assert_allclose(Gc, Gd, rtol=1e-8, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("observation", [{}, SENSORS])
def test_hinf_is_stable_nominally_and_over_drawn_wings(observation: dict) -> None:
    kw = {"flow_speed": 2 * U_F, "max_torque": 10.0, **observation}  # 10: no saturation in the episodes below
    h = HinfController.from_env(gym.make("TwoPlateWing-v0", **kw))
    assert np.abs(h.closed_loop_eigenvalues).max() < 1.0
    assert h.gamma >= h.design.gamma_opt > 0 and h.gamma <= 2.0 * h.design.gamma_opt * (1 + 1e-6)
    assert 0 < h.design.robust_gain <= h.gamma * (1 + 1e-9)
    share = stability_probability(h, draws=100, seed=1)
    assert share.share >= 0.95 and share.draws == 100
    # it flies: the episodes decay (no saturation); with measurement noise each ends near the noise-driven
    # level whatever its start, so the check is of the episodes' mean (one small start may end above half of it)
    batch = rollout(h, episodes=4, seed=0, env_kwargs=kw, check_free_motion=False)
    assert not batch.terminated.any()
    final = np.linalg.norm(batch.states[-1], axis=1)
    assert final.mean() < 0.5 * np.linalg.norm(batch.states[0], axis=1).mean()


@pytest.mark.slow
def test_hinf_resets_and_restarts_rows() -> None:
    env = gym.make("TwoPlateWing-v0", **SENSORS)
    h = HinfController.from_env(env)
    obs, _ = env.reset(seed=0)
    first, _ = h.predict(obs)
    for _ in range(5):
        obs, *_ = env.step(h.predict(obs)[0])
    obs0, _ = env.reset(seed=0)
    np.testing.assert_allclose(h.predict(obs0, episode_start=True)[0], first, atol=1e-7)
    h.reset()
    np.testing.assert_allclose(h.predict(obs0)[0], first, atol=1e-7)


# ----------------------------------------------------------------------------------------------
# Margins, closed-loop boundaries, stability under spreads
# ----------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_closed_loop_boundary_of_the_lqr_agrees_with_the_eigen_analysis() -> None:
    lqr = LQRController.from_env(gym.make("TwoPlateWing-v0"))
    b = closed_loop_boundary(lqr, n_grid=30)
    ref = closed_loop_speeds(lqr).above_design
    assert b.kind == ref.instability == "divergence"
    assert b.flow_speed == pytest.approx(ref.critical_speed, rel=1e-6)
    assert b.tolerance <= 1e-7 * b.flow_speed * 1.01
    # the same family for LQG with the whole state measured, and a scheduled gain goes further
    lqg = LQGController.from_env(gym.make("TwoPlateWing-v0"))
    assert closed_loop_boundary(lqg, n_grid=30).flow_speed == pytest.approx(b.flow_speed, rel=1e-6)
    sched = ScheduledLQRController.from_env(gym.make("TwoPlateWing-v0", flow_speed=(0.2, 2.0)), speeds=5)
    bs = closed_loop_boundary(sched, n_grid=20, u_max=4.0)
    assert bs.design_speed == 0.2 and bs.flow_speed > b.flow_speed


@pytest.mark.slow
def test_margins_at_each_actuator() -> None:
    env = gym.make("TwoPlateWing-v0")
    lqr = LQRController.from_env(env)
    m = loop_margins(lqr)
    # discrete LQR: at least ~60 deg of phase at every actuator, no upper gain bound here
    assert min(m.phase_margin) > 60 and all(g == np.inf for g in m.gain_margin_upper)
    assert 0 < m.mimo_disk_margin <= min(m.disk_margin) + 1e-9
    # the single-loop disk margin is python-control's
    model = env.unwrapped.linear_model()
    fb = linear_feedback(lqr)
    L = control.ss(*_input_loop(model.discrete.Ad, model.discrete.Bd, model.C, fb, 2), np.zeros((1, 1)), model.dt)
    alpha, _, _ = control.disk_margins(L, np.logspace(-4, np.log10(0.999 * np.pi / model.dt), 1500))
    assert m.disk_margin[2] == pytest.approx(float(alpha), rel=1e-9)
    # the gain margin is a real one: that gain on loop 0 destabilizes, slightly less does not
    from agents.controllers.margins import closed_loop_matrix

    def radius(k: float) -> float:
        scaled = fb.D.copy()
        scaled[0] *= k
        from agents.controllers.margins import LinearFeedback

        return float(
            np.abs(
                np.linalg.eigvals(
                    closed_loop_matrix(model, LinearFeedback(fb.A, fb.B, fb.C, scaled, fb.dt, fb.inputs, fb.outputs))
                )
            ).max()
        )

    lo = m.gain_margin_lower[0]
    assert lo > 0 and radius(0.98 * lo) > 1.0 > radius(1.02 * lo)


@pytest.mark.slow
def test_margins_report_for_each_design() -> None:
    kw = {"flow_speed": 2 * U_F, **SENSORS}
    env = gym.make("TwoPlateWing-v0", **kw)
    for controller in (LQGController.from_env(env), HinfController.from_env(env), MPCController.from_env(env)):
        r = margins(controller, draws=20, n_grid=20)
        assert r.stability.draws == 20 and 0 <= r.stability.share <= 1
        assert r.boundary.flow_speed is None or r.boundary.flow_speed > 2 * U_F
        d = r.to_dict()
        assert set(d) == {"controller", "design_speed", "margins", "closed_loop_boundary", "stability_probability"}
        assert len(d["margins"]["phase_margin"]) == 4


# ----------------------------------------------------------------------------------------------
# Errors
# ----------------------------------------------------------------------------------------------


def test_design_errors_name_the_speed_and_the_sensors() -> None:
    wing = PRESETS["fig2"].replace(gamma1=0.0)  # theta1 decoupled from bending
    blind = gym.make(
        "TwoPlateWing-v0", params=wing, observation="sensors", sensors=[{"type": "angle", "dof": "theta1"}]
    )
    with pytest.raises(ControlDesignError, match=r"u = 0.3 is not detectable from the sensors \['angle_theta1'\]"):
        LQGController.from_env(blind)
    with pytest.raises(ControlDesignError, match=r"u = 0.3 is not detectable from the sensors \['angle_theta1'\]"):
        MPCController.from_env(blind)
    with pytest.raises(
        ControlDesignError,
        match=r"H-infinity synthesis has no solution at u = 0.3 for the sensors "
        r"\['angle_theta1'\]",
    ):
        HinfController.from_env(blind)
    weak = gym.make("TwoPlateWing-v0", params=wing, actuated=("theta1",), **SENSORS)
    for cls in (LQGController, MPCController):
        with pytest.raises(
            ControlDesignError,
            match=r"u = 0.3 is not stabilizable with these actuators.*\(actuators "
            r"\['theta1'\], sensors \['accel1",
        ):
            cls.from_env(weak)
    with pytest.raises(
        ControlDesignError,
        match=r"u = 0.3 is not stabilizable.*\(actuators \['theta1'\], sensors "
        r"\['phi1', 'phi2'",
    ):
        MPCController.from_env(gym.make("TwoPlateWing-v0", params=wing, actuated=("theta1",)))
    with pytest.raises(ControlDesignError, match=r"no solution at u = 0.3 for the sensors \['accel1"):
        HinfController.from_env(weak)


def test_option_errors() -> None:
    env = gym.make("TwoPlateWing-v0")
    with pytest.raises(InvalidParameterError, match=r"horizon must be an integer >= 1 and <= 500, got 0"):
        MPCController.from_env(env, horizon=0)
    with pytest.raises(InvalidParameterError, match=r"estimator must be one of"):
        MPCController.from_env(env, estimator="guess")
    with pytest.raises(ControlDesignError, match=r"estimator='observation' needs the plant's whole state"):
        MPCController.from_env(gym.make("TwoPlateWing-v0", **SENSORS), estimator="observation")
    with pytest.raises(InvalidParameterError, match=r"force_noise must be >= 0"):
        LQGController.from_env(env, force_noise=-1.0)
    with pytest.raises(ControlDesignError, match=r"no process noise"):
        LQGController.from_env(env, force_noise=0.0)
    with pytest.raises(InvalidParameterError, match=r"gamma_factor must be > 1"):
        HinfController.from_env(env, gamma_factor=1.0)
    with pytest.raises(InvalidParameterError, match=r"uncertainty: unknown parameter\(s\) \['bogus'\]"):
        HinfController.from_env(env, uncertainty={"bogus": 0.1})
    sampled = gym.make("TwoPlateWing-v0", flow_speed=(0.2, 0.4))
    for cls in (LQGController, MPCController, HinfController):
        with pytest.raises(InvalidParameterError, match="give flow_speed="):
            cls.from_env(sampled)
    with pytest.raises(InvalidParameterError, match=r"draws must be an integer >= 1, got 0"):
        stability_probability(LQRController.from_env(env), draws=0)
    with pytest.raises(InvalidParameterError, match=r"uncertainty must name at least one parameter spread"):
        stability_probability(LQRController.from_env(env), uncertainty={})
    with pytest.raises(InvalidParameterError, match=r"eps must be > 0"):
        MPCController.from_env(env, eps=0.0)
    with pytest.raises(InvalidParameterError, match=r"level must be >= 0"):
        HinfController.from_env(env, level=-1.0)
    with pytest.raises(InvalidParameterError, match=r"linear controller of agents.controllers"):
        linear_feedback(object())
    unstable = LQRController.from_env(env)
    unstable.K = np.zeros_like(unstable.K)
    with pytest.raises(ControlDesignError, match=r"loop of LQRController and the plant at u = 0.3 is unstable"):
        loop_margins(unstable)


# ----------------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="flutter-env")
    sub = p.add_subparsers(dest="command")
    add_commands(sub)
    return p


@pytest.mark.slow
@pytest.mark.parametrize(
    "command", [["lqg", "--observation", "sensors", "--obs-noise", "0.01"], ["mpc", "--rate-limit", "1.0"], ["hinf"]]
)
def test_cli_json(command: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert commands.run(_parser(), [*command, "--draws", "20", "--u-max", "3", "--n-grid", "20", "--json"]) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)  # the progress goes to stderr, one JSON object to stdout
    assert out["stability_probability"]["draws"] == 20
    for part in (
        "loop margins at each actuator (a loop of ",
        "loop margins: the loop broken at phi1",
        "closed-loop boundary (20 speeds up to u_max = 3)",
        "stability probability: ",
    ):
        assert part in captured.err, captured.err
    assert len(out["margins"]["disk_margin"]) == 4
    assert out["closed_loop_boundary"]["design_speed"] == pytest.approx(0.3)
    key = {"lqg": "estimator_eigenvalues", "mpc": "terminal_cost_P", "hinf": "gamma"}[command[0]]
    assert key in out
    if command[0] == "hinf":
        h = HinfController.from_env(gym.make("TwoPlateWing-v0"))
        assert out["gamma"] == pytest.approx(h.gamma, rel=1e-9)


@pytest.mark.slow
def test_cli_text_and_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert commands.run(_parser(), ["lqg", "--draws", "0", "--u-max", "1", "--n-grid", "10"]) == 0
    text = capsys.readouterr().out
    assert "LQG on the env's model" in text and "disk a" in text and "open-loop flutter speed: 0.151751" in text
    with pytest.raises(SystemExit) as exc:
        commands.run(_parser(), ["lqg", "--param", "gamma1=0", "--actuated", "theta1", "--draws", "0"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        "flutter-env lqg: error: the model at flow speed u = 0.3 is not stabilizable"
    )
    with pytest.raises(SystemExit) as exc:
        commands.run(_parser(), ["hinf", "--uncertainty", "bogus=0.1", "--draws", "0"])
    assert exc.value.code == 2
    assert "uncertainty: unknown parameter(s) ['bogus']" in capsys.readouterr().err


def test_a_design_on_an_env_that_draws_its_speed_needs_the_speed_and_names_the_schedule() -> None:
    sampled = gym.make("TwoPlateWing-v0", flow_speed=(0.3, 0.6))
    sensed = gym.make("TwoPlateWing-v0", **SENSORS, flow_speed=(0.3, 0.6))
    with pytest.raises(ValueError, match=r"draws its flow speed per episode.*ScheduledLQRController"):
        LQRController.from_env(sampled)
    with pytest.raises(ValueError, match=r"draws its flow speed per episode.*ScheduledLQGController"):
        LQGController.from_env(sensed)
    for cls in (MPCController, HinfController):
        with pytest.raises(ValueError, match=r"draws its flow speed per episode: give flow_speed=$"):
            cls.from_env(sensed)
    assert LQGController.from_env(sensed, flow_speed=0.45).design_speed == pytest.approx(0.45)


# ----------------------------------------------------------------------------------------------
# The stability probability draws what its accuracy needs (issue 30: a large plant ran for minutes)
# ----------------------------------------------------------------------------------------------


def test_wilson_interval_of_known_shares() -> None:
    from agents.controllers.margins import wilson_interval

    z2 = 1.959963984540054**2
    lo, hi = wilson_interval(100, 100)
    assert hi == 1.0 and lo == pytest.approx(100 / (100 + z2), rel=1e-12)
    lo, hi = wilson_interval(50, 100)
    assert (lo + hi) / 2 == pytest.approx(0.5, abs=1e-12) and (hi - lo) / 2 == pytest.approx(0.09617, abs=1e-5)
    assert wilson_interval(0, 0) == (0.0, 1.0)


@pytest.mark.slow
def test_stability_probability_stops_once_its_interval_is_narrow_and_agrees_with_the_full_count() -> None:
    lqr = LQRController.from_env(gym.make("TwoPlateWing-v0"))
    seen: list[tuple[int, int, int]] = []
    # every wing stable: 100 wings give the interval [0.963, 1], within the default 0.02: the default
    # analysis of any such loop (a delay of 50 steps: ~400 states) stops there, not at 1000 wings
    quick = stability_probability(lqr, progress=lambda *a: seen.append(a))
    assert (quick.draws, quick.stable, quick.max_draws, quick.tolerance) == (100, 100, 1000, 0.02)
    assert seen == [(50, 1000, 50), (100, 1000, 100)] and quick.interval[0] == pytest.approx(0.96300650, abs=1e-8)
    # near the closed-loop boundary about half the wings are stable: the interval stays wide, every draw runs
    u = 0.97 * closed_loop_boundary(lqr, n_grid=30).flow_speed
    half = stability_probability(lqr, flow_speed=u, draws=150)
    assert half.draws == 150 and 0.3 < half.share < 0.7 and (half.interval[1] - half.interval[0]) / 2 > 0.02
    # the wings are the same whatever the stopping point: a stop after 100 counts what 100 fixed draws count
    early = stability_probability(lqr, flow_speed=u, draws=1000, tolerance=0.2)
    fixed = stability_probability(lqr, flow_speed=u, draws=early.draws, tolerance=0.0)
    assert early.draws == 100 and (early.stable, early.share) == (fixed.stable, fixed.share)
    with pytest.raises(InvalidParameterError, match="tolerance must be"):
        stability_probability(lqr, tolerance=0.7)


# ----------------------------------------------------------------------------------------------
# The LQR on the plant with its actuator states, computed from the commands sent
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "actuator", [{"bandwidth": 20.0, "rate_limit": 2.0, "delay": 1}, {"bandwidth": 10.0, "rate_limit": 0.3, "delay": 2}]
)
def test_lqr_actuator_states_are_the_envs_along_episodes(actuator: dict) -> None:
    kw = {"actuator": actuator, "flow_speed": 3 * U_F, "init_scale": 0.2, "observe_flow_speed": True}
    env = gym.make("TwoPlateWing-v0", **kw)
    for controller in (LQRController.from_env(env), ScheduledLQRController.from_env(env, speeds=[2 * U_F, 4 * U_F])):
        names = controller.actuator.names
        lag = [i for i, n in enumerate(names) if n.startswith("tau_")]
        newest = [i for i, n in enumerate(names) if n.startswith("delay1_")]
        assert len(lag) == len(newest) == 4 and len(names) == 4 * (1 + actuator["delay"])
        errors, commands = [], []
        for seed in (0, 1):  # two episodes: the second restarts the rows at episode_start
            obs, _ = env.reset(seed=seed)
            start = True
            for _ in range(80):
                action, _ = controller.predict(obs, episode_start=start)
                start = False
                obs, _, terminated, _, info = env.step(action)
                s = controller.actuator.values[0]
                errors.append(np.abs(s[lag] - info["torque"]).max())  # the lag's state: the applied torque
                errors.append(np.abs(s[newest] - info["torque_command"]).max())
                commands.append(info["torque_command"])
                assert not terminated
        assert max(errors) <= 1e-12
        if actuator["rate_limit"] < 1.0:  # the rate limit binds (the command moves faster than it lets through)
            assert np.abs(np.diff(commands, axis=0)).max() > 2 * actuator["rate_limit"] * env.unwrapped.config.dt


def test_lqr_with_actuator_states_is_the_designed_loop_and_sensors_stay_out() -> None:
    env = gym.make("TwoPlateWing-v0", actuator={"bandwidth": 20.0, "delay": 1}, flow_speed=3 * U_F)
    lqr = LQRController.from_env(env)
    model = env.unwrapped.linear_model()
    ev = np.linalg.eigvals(closed_loop_matrix(model, linear_feedback(lqr)))
    # the loop [z; s]: the design's eigenvalues and the (exact, here zero-error) reconstruction's own
    np.testing.assert_allclose(np.abs(ev).max(), np.abs(lqr.closed_loop_eigenvalues).max(), rtol=1e-9)
    with pytest.raises(ControlDesignError, match="state feedback needs the plant's whole state"):
        LQRController.from_env(gym.make("TwoPlateWing-v0", actuator={"bandwidth": 20.0}, **SENSORS))
    fault = {"actuator": "phi1", "kind": "stuck", "at": 10.0}
    with pytest.raises(ControlDesignError, match="actuator fault"):
        LQRController.from_env(gym.make("TwoPlateWing-v0", actuator={"delay": 1}, faults=fault))


@pytest.fixture(scope="module")
def classical_set():
    from agents.benchmark.config import load_benchmark

    return load_benchmark(None, "classical")


@pytest.mark.filterwarnings("ignore:flow_speed .* is above the divergence speed:UserWarning")
@pytest.mark.parametrize(
    ("track", "factor", "name"),
    [("actuator", 4.0, "lqr_fixed"), ("actuator", 2.0, "lqr"), ("actuator", 3.0, "hinf"), ("coupled", 1.03, "hinf")],
)
def test_benchmark_designs_synthesize_and_stabilize_on_their_tracks(classical_set, track, factor, name) -> None:
    from agents.benchmark.controllers import classical

    t = next(x for x in classical_set.tracks if x.name == track)
    sc = next(s for s in t.scenarios() if s.factor == factor)
    controller = classical(name, t, sc, classical_set)
    batch = rollout(controller, episodes=3, seed=classical_set.seed, env_kwargs=t.env_kwargs(sc), max_steps=400)
    assert not batch.terminated.any()
    norms = np.linalg.norm(batch.states, axis=2)
    assert (norms[-1] < 0.1 * norms[0]).all()
    assert np.isfinite(batch.free_growth).all() and (batch.free_growth < 1.0).all()
