"""LQR baselines on the environment's own model (dm_control's optimality test and more)."""

from __future__ import annotations

import json
import subprocess
import sys

import control
import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from agents.closed_loop import closed_loop_speeds, saturated_boundary, stabilized_share
from agents.controllers.lqr import ContinuousLQRController, LQRController, ScheduledLQRController
from flutter_env.analysis import flutter_speed
from flutter_env.errors import ControlDesignError
from flutter_env.params import PRESETS


def _episode_cost(env: gym.Env, controller, seed: int) -> tuple[float, np.ndarray, int]:
    obs, info = env.reset(seed=seed)
    total, steps, done = 0.0, 0, False
    while not done:
        action, _ = controller.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        total -= reward
        steps += 1
        done = terminated or truncated
    return total, info["state"], steps


@pytest.mark.parametrize("preset", ["fig2", "fig3"])
def test_unsaturated_lqr_episode_costs_x0_P_x0(preset: str) -> None:
    """dm_control's LQR optimality test: summed cost through env.step equals x0' P x0."""
    env = gym.make("TwoPlateWing-v0", params=preset, flow_speed=0.3, max_torque=1e3)
    controller = LQRController.from_env(env)
    for seed in range(4):
        cost, x0, steps = _episode_cost(env, controller, seed)
        assert steps == 1000  # never terminated
        assert cost == pytest.approx(controller.cost(x0), rel=1e-3)


def test_lqr_is_built_from_the_env_matrices_with_dt_weights() -> None:
    env = gym.make("TwoPlateWing-v0", flow_speed=0.4, Q=np.diag(np.arange(1, 9)), R=[0.3, 0.2, 0.2, 0.1])
    controller = LQRController.from_env(env)
    lm = env.unwrapped.linear_model()
    K, P, _ = control.dlqr(lm.discrete.Ad, lm.discrete.Bd, lm.Q * lm.dt, lm.R * lm.dt)
    np.testing.assert_allclose(controller.K, K, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(controller.P, P, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(
        np.sort_complex(controller.closed_loop_eigenvalues),
        np.sort_complex(np.linalg.eigvals(lm.discrete.Ad - lm.discrete.Bd @ K)),
        atol=1e-12,
    )
    # expected cost over the initial distribution, and its Monte Carlo check
    assert controller.expected_cost() == pytest.approx(0.05**2 * np.trace(P[:4, :4]))
    rng = np.random.default_rng(0)
    x0 = np.zeros((20_000, 8))
    x0[:, :4] = rng.normal(0, 0.05, (20_000, 4))
    mc = np.einsum("ni,ij,nj->n", x0, P, x0).mean()
    assert mc == pytest.approx(controller.expected_cost(), rel=0.03)


@pytest.mark.parametrize("preset", ["fig2", "fig3"])
def test_closed_loop_stable_above_flutter_open_loop_not(preset: str) -> None:
    uf = flutter_speed(PRESETS[preset])
    for factor in (1.5, 2.0, 4.0):
        env = gym.make("TwoPlateWing-v0", params=preset, flow_speed=factor * uf)
        controller = LQRController.from_env(env)
        assert np.abs(controller.closed_loop_eigenvalues).max() < 1.0
        assert np.abs(np.linalg.eigvals(env.unwrapped.linear_model().discrete.Ad)).max() > 1.0


def test_perturbed_gain_costs_more() -> None:
    """Optimality is real: any perturbation of K raises the cost from every initial state."""
    env = gym.make("TwoPlateWing-v0", flow_speed=0.3)
    c = LQRController.from_env(env)
    lm = env.unwrapped.linear_model()
    Ad, Bd, Qd, Rd = lm.discrete.Ad, lm.discrete.Bd, lm.Q * lm.dt, lm.R * lm.dt

    def cost_matrix(K: np.ndarray) -> np.ndarray:
        Acl = Ad - Bd @ K
        assert np.abs(np.linalg.eigvals(Acl)).max() < 1
        return scipy.linalg.solve_discrete_lyapunov(Acl.T, Qd + K.T @ Rd @ K)

    np.testing.assert_allclose(cost_matrix(c.K), c.P, rtol=1e-8, atol=1e-12)
    rng = np.random.default_rng(1)
    for _ in range(5):
        dK = 0.05 * c.K * rng.normal(size=c.K.shape)  # 5 % per entry
        excess = np.linalg.eigvalsh(cost_matrix(c.K + dK) - c.P)
        assert excess.min() > -1e-10 and excess.max() > 1e-6
    # and through env.step, unsaturated
    env_big = gym.make("TwoPlateWing-v0", flow_speed=0.3, max_torque=1e3)
    c_big = LQRController.from_env(env_big)
    perturbed = LQRController(c_big.design, c_big.config)
    perturbed.K = c_big.K * 1.3
    for seed in range(3):
        assert _episode_cost(env_big, perturbed, seed)[0] > _episode_cost(env_big, c_big, seed)[0]


def test_scheduled_equals_fixed_at_a_grid_speed_and_beats_it_elsewhere() -> None:
    env = gym.make("TwoPlateWing-v0", flow_speed=(0.2, 1.2), max_torque=1e3)
    sched = ScheduledLQRController.from_env(env, speeds=np.linspace(0.2, 1.2, 11))
    fixed = LQRController.from_env(env, flow_speed=0.5)
    np.testing.assert_allclose(sched.gain(0.5), fixed.K, rtol=1e-12, atol=1e-14)
    obs, _ = env.reset(seed=0, options={"flow_speed": 0.5})
    np.testing.assert_allclose(sched.predict(obs)[0], fixed.predict(obs)[0], atol=1e-6)
    # between grid points the gain is interpolated; batch prediction reads each speed
    K = sched.gain(0.55)
    np.testing.assert_allclose(K, 0.5 * (sched.gains_grid[3] + sched.gains_grid[4]), rtol=1e-12)
    batch = np.stack([obs, obs])
    batch[1, 8] = 1.0
    actions, _ = sched.predict(batch)
    assert actions.shape == (2, 4) and not np.allclose(actions[0], actions[1])
    # at a speed far from 0.5, the scheduled LQR costs less than the gain fixed at 0.5
    fixed_low = LQRController.from_env(env, flow_speed=0.2)
    cost_s = np.mean([_episode_cost_at(env, sched, s, 1.2) for s in range(3)])
    cost_f = np.mean([_episode_cost_at(env, fixed_low, s, 1.2) for s in range(3)])
    assert cost_s < cost_f


def _episode_cost_at(env, controller, seed, u):
    obs, _ = env.reset(seed=seed, options={"flow_speed": u})
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(controller.predict(obs)[0])
        total -= reward
        done = terminated or truncated
    return total


def test_sb3_evaluate_policy_scores_lqr() -> None:
    vec = make_vec_env("TwoPlateWing-v0", n_envs=2, seed=0, env_kwargs={"max_torque": 1e3})
    controller = LQRController.from_env(vec)
    returns, lengths = evaluate_policy(
        controller, vec, n_eval_episodes=8, deterministic=True, return_episode_rewards=True
    )
    assert lengths == [1000] * 8  # stabilized episodes run to the time limit
    # unsaturated: each return is -x0' P x0 for a random x0, so their mean is near -E[x0' P x0]
    expected = controller.expected_cost()
    assert len(set(returns)) == 8 and all(r < 0 for r in returns)
    assert -3 * expected < np.mean(returns) < -expected / 3


def test_noisy_observations_reach_the_controller() -> None:
    env = gym.make("TwoPlateWing-v0", obs_noise=0.05)
    c = LQRController.from_env(env)
    obs, info = env.reset(seed=0)
    expected = np.clip(-(c.K @ obs.astype(float)) / c.max_torque, -1, 1)
    np.testing.assert_allclose(c.predict(obs)[0], expected, rtol=1e-6, atol=1e-7)
    assert not np.allclose(c.torque(obs), c.torque(info["state"]), atol=1e-4)


def test_continuous_lqr_for_analysis() -> None:
    env = gym.make("TwoPlateWing-v0", flow_speed=0.3)
    c = ContinuousLQRController.from_env(env)
    lm = env.unwrapped.linear_model()
    K, _, _ = control.lqr(lm.continuous.A, lm.continuous.B, lm.Q, lm.R)
    np.testing.assert_allclose(c.K, K, rtol=1e-10, atol=1e-12)
    assert np.all(c.closed_loop_eigenvalues.real < 0)


def test_design_errors_name_the_speed() -> None:
    wing = PRESETS["fig2"].replace(gamma1=0.0)  # theta1 decoupled from bending
    env = gym.make("TwoPlateWing-v0", params=wing, actuated=("theta1",), flow_speed=0.3)
    with pytest.raises(ControlDesignError, match=r"u = 0.3 is not stabilizable"):
        LQRController.from_env(env)
    with pytest.raises(ValueError, match="give flow_speed="):
        LQRController.from_env(gym.make("TwoPlateWing-v0", flow_speed=(0.2, 0.4)))
    with pytest.raises(ValueError, match="observe_flow_speed=True"):
        ScheduledLQRController.from_env(gym.make("TwoPlateWing-v0"), speeds=[0.2, 0.4])
    with pytest.raises(ValueError, match="observation must have shape"):
        LQRController.from_env(gym.make("TwoPlateWing-v0")).predict(np.zeros(5))


def test_closed_loop_boundaries() -> None:
    uf = flutter_speed(PRESETS["fig2"])
    env = gym.make("TwoPlateWing-v0", flow_speed=1.1 * uf)
    report = closed_loop_speeds(LQRController.from_env(env))
    assert report.open_loop_flutter_speed == pytest.approx(uf)
    assert report.ratio > 1.5 and report.above_design.critical_speed > 1.1 * uf
    # a zero gain is the open loop
    zero = closed_loop_speeds(np.zeros((4, 8)), PRESETS["fig2"], actuated=("phi1", "phi2", "theta1", "theta2"), dt=0.1)
    assert zero.speeds.flutter_speed == pytest.approx(uf, abs=1e-9)
    sched = ScheduledLQRController.from_env(gym.make("TwoPlateWing-v0", flow_speed=(0.2, 2.0)), speeds=5)
    assert closed_loop_speeds(sched, u_max=2.0, n_grid=41).speeds.critical_speed is None


@pytest.mark.slow
def test_saturated_boundary_by_simulation() -> None:
    kw = {"max_torque": 0.01, "init_scale": 0.2}
    fixed = LQRController.from_env(gym.make("TwoPlateWing-v0", flow_speed=0.3, **kw))
    shares = [stabilized_share(fixed, u, episodes=20, env_kwargs=kw) for u in (0.1, 0.3, 1.0)]
    assert shares[0] == 1.0 and shares[0] >= shares[1] >= shares[2] and shares[2] < 0.5
    result = saturated_boundary(fixed, np.linspace(0.1, 1.0, 10), episodes=20, env_kwargs=kw, tol=0.01)
    assert result.flow_speed is not None and 0.1 <= result.flow_speed < 1.0
    assert stabilized_share(fixed, result.flow_speed, episodes=20, env_kwargs=kw) >= 0.95


@pytest.mark.slow
def test_lqr_cli_json() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "agents", "lqr", "--preset", "fig2", "--flow-speed", "0.3", "--json"],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    out = json.loads(proc.stdout)
    for key in ("K", "closed_loop_eigenvalues", "expected_cost", "closed_loop_flutter_speed"):
        assert key in out
    assert np.array(out["K"]).shape == (4, 8)
    assert all(np.hypot(re, im) < 1 for re, im in out["closed_loop_eigenvalues"])
    c = LQRController.from_env(gym.make("TwoPlateWing-v0"))
    assert out["expected_cost"] == pytest.approx(c.expected_cost(), rel=1e-12)
    bad = subprocess.run(
        [sys.executable, "-m", "agents", "lqr", "--param", "gamma1=0", "--actuated", "theta1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and "not stabilizable" in bad.stderr
