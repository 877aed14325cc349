"""The realistic plant: sensors, actuator dynamics, uncertainty, air-data bias and faults.

Each is checked against an independent computation: the observation against ``C z`` of the
linear model, accelerometers against an ODE integration by scipy, the lag against its
closed-form step response, the rate limit and the delay against a literal transcription of
their definition, every drawn wing against its own zero-order hold.
"""

from __future__ import annotations

import control
import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from agents.controllers import LQRController
from flutter_env.env import TwoPlateWingEnv
from flutter_env.errors import InvalidParameterError
from flutter_env.model import DOF_NAMES, state_space
from flutter_env.params import get_preset
from flutter_env.plant.config import EnvConfig
from flutter_env.vector_env import TwoPlateWingVectorEnv


def augmented_state(env: TwoPlateWingEnv, info: dict, commands: list[np.ndarray]) -> np.ndarray:
    """The linear model's state z after a step, from the step's info and the commands so far."""
    cfg, lm = env.config, env.linear_model()
    z = np.zeros(lm.n_states)
    for j, name in enumerate(lm.state_names):
        if j < 8:
            z[j] = info["state"][j]
        elif name.startswith("tau_"):
            z[j] = info["torque"][cfg.actuated.index(name[4:])]
        elif name.startswith("held_v_"):
            z[j] = info["torque"][cfg.actuated.index(name[7:])]
        elif name == "held_w":
            z[j] = info["gust"]
        else:  # delay<i>_<actuator>: the command of i steps ago, not yet applied
            i, dof = name[5:].split("_", 1)
            past = commands[-int(i)] if len(commands) >= int(i) else np.zeros(cfg.n_act)
            z[j] = past[cfg.actuated.index(dof)]
    return z


PLANTS = {
    "sensors": {"observation": "sensors"},
    "sensors_lag_delay_dryden": {
        "observation": "sensors",
        "actuator": {"bandwidth": 5.0, "delay": 2},
        "gust": {"type": "dryden", "intensity": 0.02},
    },
    "mixed_sensors_cosine": {
        "observation": "sensors",
        "actuated": ("phi1", "theta2"),
        "actuator": {"delay": 1},
        "sensors": [
            {"type": "angle", "dof": "theta1"},
            {"type": "rate", "dof": "phi2"},
            {"type": "accel", "plate": 2, "x": 0.1, "y": 0.3},
        ],
        "gust": {"type": "1-cosine", "amplitude": 0.05, "start": 0.5},
    },
    "observed_lag": {"observe_actuator": True, "actuator": {"bandwidth": 3.0}},
    "observed_ideal": {"observe_actuator": True, "flow_speed": 0.5},
    "quasi_steady_sensors": {"aero": "quasi-steady", "flow_speed": 2.0, "observation": "sensors"},
}


@pytest.mark.parametrize("name", sorted(PLANTS))
def test_observation_is_C_z_and_the_step_is_the_linear_model(name: str) -> None:
    env = TwoPlateWingEnv(**PLANTS[name])
    lm = env.linear_model()
    ss = lm.to_control()
    assert isinstance(ss, control.StateSpace) and ss.dt == env.config.dt
    assert np.all(ss.D == 0) and np.array_equal(ss.C, lm.C)
    np.testing.assert_array_equal(ss.B[:, : env.config.n_act], lm.discrete.Bd)
    if env.config.gust is not None:
        assert ss.ninputs == env.config.n_act + 1 and np.array_equal(ss.B[:, -1], lm.discrete.Gd[:, 0])
    d = lm.discrete
    obs, info = env.reset(seed=3)
    z = np.zeros(lm.n_states)
    z[:8] = info["state"]
    np.testing.assert_allclose(obs, (lm.C @ z).astype(np.float32), rtol=1e-6, atol=1e-8)
    rng = np.random.default_rng(0)
    commands: list[np.ndarray] = []
    for _ in range(60):
        a = rng.uniform(-1, 1, env.config.n_act).astype(np.float32)
        obs, _, _, _, info = env.step(a)
        tau_cmd = env.config.max_torque * a.astype(float)
        commands.append(tau_cmd)
        z = d.Ad @ z + d.Bd @ tau_cmd + d.Gd[:, 0] * info["gust"]
        np.testing.assert_allclose(augmented_state(env.unwrapped, info, commands), z, rtol=0, atol=1e-13)
        exact = info["sensors"] if "sensors" in info else None
        y = lm.C @ z
        if exact is not None:
            np.testing.assert_allclose(exact, y, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(obs, y.astype(np.float32), rtol=1e-6, atol=1e-7)


def test_accelerometers_are_the_second_derivative_of_the_point() -> None:
    sensors = [{"type": "accel", "plate": 1, "x": -0.25, "y": 1.0}, {"type": "accel", "plate": 2, "x": 0.2, "y": 0.6}]
    gust = {"type": "1-cosine", "amplitude": 0.05, "start": 0.0, "length": 3.0}
    env = TwoPlateWingEnv(observation="sensors", sensors=sensors, gust=gust, flow_speed=0.4)
    ss = state_space(env.config.params, 0.4)
    rows = np.array([[1.0, 0, -0.25, 0], [1.0, 0.6, 0, 0.2]])  # the points' displacements c . q
    _, info = env.reset(seed=1)
    x = info["state"]
    rng = np.random.default_rng(2)
    h = 1e-3
    for _ in range(8):
        a = rng.uniform(-1, 1, 4)
        _, _, _, _, info = env.step(a)
        tau, w = env.config.max_torque * a, info["gust"]
        dt = env.config.dt
        sol = solve_ivp(
            lambda _t, s, tau=tau, w=w: ss.A @ s + ss.B @ tau + ss.G[:, 0] * w,
            (0.0, dt + h),
            x,
            t_eval=[dt - h, dt, dt + h],
            rtol=1e-12,
            atol=1e-15,
            method="DOP853",
        )
        q = sol.y[:4]
        second = (rows @ q[:, 2] - 2 * rows @ q[:, 1] + rows @ q[:, 0]) / h**2
        np.testing.assert_allclose(info["sensors"], second, rtol=1e-5, atol=1e-8)
        np.testing.assert_allclose(info["state"], sol.y[:, 1], atol=1e-11)
        x = info["state"]


def test_lag_step_response_is_one_minus_exp() -> None:
    wa, mt = 4.0, 0.2
    env = TwoPlateWingEnv(actuator={"bandwidth": wa}, max_torque=mt, init_scale=0.0)
    env.reset(seed=0)
    for k in range(1, 30):
        _, _, _, _, info = env.step(np.ones(4, dtype=np.float32))
        np.testing.assert_allclose(info["torque"], mt * (1 - np.exp(-wa * k * env.config.dt)), rtol=1e-12)
        np.testing.assert_allclose(info["torque_command"], mt)


def test_rate_limit_and_delay_follow_their_definitions() -> None:
    r, d, mt, dt = 0.7, 3, 0.2, 0.1
    env = TwoPlateWingEnv(actuator={"rate_limit": r, "delay": d}, max_torque=mt)
    env.reset(seed=0)
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1.5, 1.5, (40, 4))
    v = np.zeros(4)
    for k, a in enumerate(actions):
        _, _, _, _, info = env.step(a)
        cmd = mt * np.clip(actions[k - d], -1, 1) if k >= d else np.zeros(4)  # delayed by d steps
        v = v + np.clip(cmd - v, -r * dt, r * dt)  # then rate-limited
        np.testing.assert_array_equal(info["torque"], v)
        np.testing.assert_array_equal(info["torque_command"], mt * np.clip(a, -1, 1))


@pytest.mark.parametrize("kind", ["stuck", "loss"])
def test_faults_hold_or_scale_one_actuator_from_the_drawn_time(kind: str) -> None:
    env = TwoPlateWingEnv(faults={"actuator": "theta1", "kind": kind, "effectiveness": 0.4, "at": [1.0, 3.0]})
    times = []
    for seed in range(6):
        _, info = env.reset(seed=seed)
        t = info["fault"]["time"]
        assert 1.0 <= t <= 3.0 and info["fault"]["actuator"] == "theta1" and not info["fault"]["active"]
        times.append(t)
        k_fault = int(np.ceil(t / env.config.dt - 1e-9))
        last = None
        for k in range(40):
            a = np.full(4, 0.5 if k % 2 else -0.5, dtype=np.float32)
            _, _, _, _, info = env.step(a)
            assert info["fault"]["active"] == (k >= k_fault)
            j = 2  # theta1
            if k < k_fault:
                assert info["torque"][j] == 0.2 * float(a[j])
                last = info["torque"][j]
            elif kind == "stuck":
                assert info["torque"][j] == last
            else:
                assert info["torque"][j] == pytest.approx(0.4 * 0.2 * float(a[j]), rel=1e-15)
            np.testing.assert_array_equal(np.delete(info["torque"], j), 0.2 * np.delete(a, j).astype(float))
    assert len(set(times)) == 6


UNCERTAIN = {"uncertainty": {"k1": 0.2, "g1": 0.2, "chi": 0.1, "c1": [0.5, 1.5]}, "flow_speed": (0.2, 0.5)}


def test_every_draw_steps_with_its_own_zero_order_hold() -> None:
    env = TwoPlateWingEnv(**UNCERTAIN)
    nominal = env.config.params
    seen = []
    for seed in range(5):
        _, info = env.reset(seed=seed)
        p, u = info["params"], info["flow_speed"]
        seen.append(p)
        d = state_space(p, u).discretize(env.config.dt)
        x, a = info["state"], np.array([0.3, -0.2, 0.1, 0.4])
        _, _, _, _, info = env.step(a)
        np.testing.assert_allclose(info["state"], d.Ad @ x + d.Bd @ (0.2 * a), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(env.unwrapped.linear_model(true=True).discrete.Ad, d.Ad, rtol=1e-12, atol=1e-15)
        # the design model stays the nominal wing
        np.testing.assert_array_equal(
            env.unwrapped.linear_model().discrete.Ad, state_space(nominal, u).discretize(env.config.dt).Ad
        )
        for name in ("k1", "g1", "chi"):
            assert np.exp(-3 * 0.2) * 0.999 <= getattr(p, name) / getattr(nominal, name) <= np.exp(3 * 0.2) * 1.001
        assert 0.5 <= p.c1 / nominal.c1 <= 1.5
        assert p.k2 == nominal.k2 and p.xi == nominal.xi
    assert len({p.k1 for p in seen}) == 5
    # the same seeds draw the same wings in the vector env, and each sub-env steps with its own matrices
    envs = TwoPlateWingVectorEnv(5, **UNCERTAIN)
    _, vinfo = envs.reset(seed=0)
    assert list(vinfo["params"]) == seen
    explicit = get_preset("fig2", k1=0.3)
    _, info = env.reset(options={"params": explicit, "flow_speed": 0.3})
    assert info["params"] == explicit and env.unwrapped.params == explicit


@pytest.mark.parametrize(
    "kwargs",
    [
        {"uncertainty": {"k1": 0.2, "chi": 0.1}},
        {
            "uncertainty": {"k2": 0.3},
            "faults": {"actuator": "phi1", "kind": "loss", "at": [0.0, 1.0]},
            "gust": {"type": "1-cosine", "amplitude": 0.05},
            "max_torque": [0.1, 0.2, 0.3, 0.4],
        },
        {"uncertainty": {"g1": 0.2}, "observe_flow_speed": True},
        {"uncertainty": {"g1": 0.2}, "observation": "sensors"},
    ],
)
def test_a_batch_of_step_matrices_is_each_wings_own(kwargs: dict) -> None:
    """``Kernel.step_matrices`` of k drawn wings (one batched zero-order hold) is each wing's matrix built alone."""
    from flutter_env.plant.kernel import Kernel
    from flutter_env.plant.starts import draw_counts, episode_starts

    kernel = Kernel(EnvConfig(**kwargs))
    cfg, k = kernel.cfg, 5
    rng = np.random.default_rng(3)
    n_unif, n_norm = draw_counts(cfg)
    starts = episode_starts(cfg, rng.random((k, n_unif)), rng.standard_normal((k, n_norm)))
    u_obs = starts.u * 1.01
    batch = kernel.step_matrices(starts.u, list(starts.params), u_obs).F
    for row in range(k):
        own = kernel.step_matrices(starts.u[row : row + 1], [starts.params[row]], u_obs[row : row + 1]).F[0]
        np.testing.assert_allclose(batch[row], own, rtol=0, atol=1e-14)
        assert np.abs(own).max() > 0.1
    if cfg.observe_flow_speed:  # the observed speed's row reads the constant column
        np.testing.assert_array_equal(batch[:, cfg.n_channels, kernel.layout.z_one], u_obs)


def test_draws_off_the_chord_are_redrawn_and_too_wide_spreads_say_so() -> None:
    env = TwoPlateWingEnv(uncertainty={"xi": [0.5, 2.5]})  # xi = 0.125 * f must stay <= a = 0.25: f <= 2
    for seed in range(20):
        _, info = env.reset(seed=seed)
        assert info["params"].xi <= 0.25
    with pytest.raises(ValueError, match=r"too wide.*narrow them"):
        TwoPlateWingEnv(uncertainty={"xi": [2.5, 3.0]}).reset(seed=0)


def test_a_drawn_wing_is_the_first_valid_candidate_of_its_row() -> None:
    from flutter_env.params import WingParams, get_preset
    from flutter_env.uncertainty import CANDIDATES, draw_param_table, parse_uncertainty

    nominal = get_preset("fig2")
    U = np.random.default_rng(5).random((400, CANDIDATES))
    U[:3, :4] = 0.9  # rows whose first four candidates are all off the chord
    table = draw_param_table(nominal, parse_uncertainty({"xi": [0.5, 2.5]}), U)
    first = np.argmax(0.5 + 2.0 * U <= 2.0, axis=1)  # xi = 0.125 f <= a = 0.25
    assert (first > 0).sum() > 50 and (first[:3] >= 4).all()
    xi = table[:, WingParams.names().index("xi")]
    np.testing.assert_array_equal(xi, nominal.xi * (0.5 + 2.0 * U[np.arange(400), first]))


def test_air_data_bias_shifts_the_observed_speed_only() -> None:
    env = TwoPlateWingEnv(flow_speed_bias=[-0.1, 0.1], observe_flow_speed=True)
    errors = []
    for seed in range(10):
        obs, info = env.reset(seed=seed)
        e = info["observed_flow_speed"] / info["flow_speed"] - 1
        errors.append(e)
        assert -0.1 <= e <= 0.1 and obs[-1] == np.float32(info["observed_flow_speed"])
        assert info["flow_speed"] == 0.3
        obs, _, _, _, info = env.step(np.zeros(4))
        assert obs[-1] == np.float32(0.3 * (1 + e)) and info["flow_speed"] == 0.3
    assert np.ptp(errors) > 0.05
    assert env.observation_space.contains(obs)


def test_lqr_on_the_augmented_plant_is_exactly_optimal() -> None:
    env = TwoPlateWingEnv(actuator={"bandwidth": 6.0}, observe_actuator=True, max_torque=1e3)
    lqr = LQRController.from_env(env)
    assert lqr.K.shape == (4, 12)
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        total = 0.0
        for _ in range(1000):
            obs, reward, terminated, _, _ = env.step(lqr.predict(obs)[0])
            total -= reward
            assert not terminated
        assert total == pytest.approx(lqr.cost(info["state"]), rel=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"sensors": [{"type": "angle", "dof": "phi1"}]}, "sensors are read only with observation='sensors'"),
        (
            {"observation": "sensors", "sensors": [{"type": "accel", "plate": 3, "x": 0, "y": 0}]},
            r"sensors\[0\] plate must be one of \[1, 2\]",
        ),
        (
            {"observation": "sensors", "sensors": [{"type": "accel", "plate": 1, "x": 0.3, "y": 0}]},
            r"sensors\[0\] x must be >= -0.25 and <= 0.25 \(on the chord",
        ),
        ({"observation": "sensors", "sensors": [{"type": "gps"}]}, r"sensors\[0\] type must be one of"),
        ({"observation": "sensors", "sensors": []}, "at least one sensor"),
        ({"observation": "sensors", "obs_noise": [0.1, 0.2]}, r"one per observed channel \(4: accel1"),
        ({"observation": "pixels"}, "observation must be one of"),
        ({"actuator": {"bandwidth": -1.0}}, "actuator bandwidth must be > 0"),
        ({"actuator": {"delay": 1.5}}, "actuator delay must be an integer"),
        ({"actuator": {"lag": 1.0}}, r"actuator: unknown key\(s\) \['lag'\]"),
        ({"uncertainty": {"k3": 0.1}}, r"uncertainty: unknown parameter\(s\) \['k3'\]"),
        ({"uncertainty": {"k1": -0.1}}, r"uncertainty\['k1'\] must be >= 0"),
        ({"flow_speed_bias": 0.05}, "flow_speed_bias needs observe_flow_speed=True"),
        ({"faults": {"actuator": "phi3"}}, "faults actuator must be one of"),
        ({"faults": {"actuator": "phi1", "kind": "broken"}}, "faults kind must be one of"),
        ({"faults": {"actuator": "phi1", "effectiveness": 1.0}}, r"faults effectiveness must be >= 0 and < 1"),
        ({"aero": "potential"}, "aero must be one of"),
    ],
)
def test_plant_keywords_name_their_errors(kwargs: dict, pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        gym.make("TwoPlateWing-v0", **kwargs)


def test_observed_speed_options_stay_in_the_observation_space() -> None:
    env = TwoPlateWingEnv(flow_speed=(0.2, 0.5))
    with pytest.raises(ValueError, match=r"must lie in the env's observed range \[0.2, 0.5\], got 0.9"):
        env.reset(options={"flow_speed": 0.9})
    envs = TwoPlateWingVectorEnv(2, flow_speed=(0.2, 0.5))
    with pytest.raises(ValueError, match="observed range"):
        envs.reset(options={"flow_speed": 0.9})
    hidden = TwoPlateWingEnv(flow_speed=0.3)  # an unobserved speed may be anything valid
    assert hidden.reset(options={"flow_speed": 0.9})[1]["flow_speed"] == 0.9


def test_flow_speed_above_divergence_warns_and_absurd_ones_are_refused() -> None:
    with pytest.warns(UserWarning, match="above the divergence speed"):
        EnvConfig(flow_speed=3.0)
    with pytest.raises(ValueError, match=r"flow_speed must be >= 0 and <= 100"):
        EnvConfig(flow_speed=1e6)
    with pytest.raises(ValueError, match=r"gust scale must be >= 0.01"):
        EnvConfig(gust={"type": "dryden", "scale": 1e-9})


def test_large_finite_states_terminate_alike_in_both_envs() -> None:
    x0 = np.zeros(8)
    x0[4] = 1e200  # a huge rate, angles within the limit
    env = TwoPlateWingEnv()
    env.reset(options={"state": x0})
    _, reward, terminated, _, _ = env.step(np.zeros(4))
    envs = TwoPlateWingVectorEnv(1)
    envs.reset(options={"state": x0})
    _, vreward, vterm, _, _ = envs.step(np.zeros((1, 4)))
    assert terminated and bool(vterm[0])
    assert reward == -np.inf and vreward[0] == -np.inf


def test_observed_states_beyond_the_bound_are_clipped_alike_in_both_envs() -> None:
    x0 = np.zeros((3, 8))
    x0[0, 4], x0[1, 5], x0[2, 6] = 150.0, -1e200, 99.99  # beyond the bound of 100, far beyond, inside
    envs = TwoPlateWingVectorEnv(3)
    vobs, _ = envs.reset(seed=0, options={"state": x0})
    vobs2, *_ = envs.step(np.zeros((3, 4)))
    assert vobs2[0, 4] == 100.0 and vobs2[1, 5] == -100.0 and envs.observation_space.contains(vobs2)
    for i in range(3):
        env = TwoPlateWingEnv()
        obs, _ = env.reset(seed=i, options={"state": x0[i]})
        obs2, *_ = env.step(np.zeros(4))
        np.testing.assert_array_equal(vobs[i], obs)
        np.testing.assert_array_equal(vobs2[i], obs2)


def test_channel_names_document_the_observation() -> None:
    cfg = EnvConfig(observation="sensors", observe_actuator=True, actuated=("phi1",), observe_flow_speed=True)
    assert cfg.channel_names == (
        "accel1(-0.25,1)",
        "accel1(0.25,1)",
        "accel2(-0.25,1)",
        "accel2(0.25,1)",
        "torque_phi1",
    )
    assert cfg.obs_dim == 6
    assert EnvConfig(observation="angles").channel_names == DOF_NAMES


def test_nonlinear_dynamics_approach_the_linear_ones_at_small_amplitude() -> None:
    """The unlinearized equations are odd: their difference from the linear step is cubic in the amplitude."""
    errors = []
    for scale in (0.02, 0.04, 0.08):
        x0 = scale * np.array([1.0, -0.5, 0.3, 0.2, 0.0, 0.1, -0.2, 0.0])
        lin, non = TwoPlateWingEnv(flow_speed=0.3), TwoPlateWingEnv(flow_speed=0.3, dynamics="nonlinear", substeps=4)
        lin.reset(options={"state": x0})
        non.reset(options={"state": x0})
        diff = 0.0
        for _ in range(20):
            a = np.zeros(4)
            xl = lin.step(a)[4]["state"]
            xn = non.step(a)[4]["state"]
            diff = max(diff, float(np.abs(xl - xn).max()))
        errors.append(diff / scale)
    ratios = [errors[i + 1] / errors[i] for i in range(2)]
    np.testing.assert_allclose(ratios, 4.0, rtol=0.15)  # relative error ~ amplitude^2


def test_nonlinear_options_need_the_nonlinear_dynamics() -> None:
    for kwargs, pattern in [
        ({"lift": "stall"}, "lift acts only with dynamics='nonlinear'"),
        ({"cubic_stiffness": {"g1": 1.0}}, "cubic_stiffness acts only"),
        ({"dynamics": "nonlinear", "actuator": {"bandwidth": 5.0}}, "lag"),
        ({"dynamics": "nonlinear", "observation": "sensors"}, "accelerometer"),
        ({"dynamics": "nonlinear", "freeplay": {"theta9": 0.1}}, "freeplay keys"),
        ({"dynamics": "nonlinear", "substeps": 0}, "substeps must be an integer >= 1"),
    ]:
        with pytest.raises(ValueError, match=pattern):
            EnvConfig(**kwargs)


# ----------------------------------------------------------------------------------------------
# Noise normals (flutter_env.plant.noise)
# ----------------------------------------------------------------------------------------------


def test_noise_normals_are_standard_normal_and_independent() -> None:
    from scipy import stats

    from flutter_env.plant.noise import noise_rows

    x = noise_rows(2**63 + 12345, 0, np.empty((100_000, 6)))
    flat = x.ravel()
    assert stats.kstest(flat, "norm").pvalue > 1e-3
    assert abs(flat.mean()) < 5 * 600_000**-0.5 and abs(flat.var() - 1.0) < 5 * (2 / 600_000) ** 0.5
    assert abs(stats.skew(flat)) < 0.02 and abs(stats.kurtosis(flat)) < 0.04
    # the tail beyond the ziggurat's base strip (its own branch) and the wedges have the normal's mass
    for edge in (3.6541528853610088, 2.0, 0.5):
        p = 2 * stats.norm.sf(edge)
        assert abs((np.abs(flat) > edge).mean() - p) < 5 * (p / 600_000) ** 0.5
    # channels, steps and keys: uncorrelated
    y = noise_rows(7, 0, np.empty((100_000, 6)))
    bound = 5 / 100_000**0.5
    assert abs(np.corrcoef(x[:, 0], x[:, 1])[0, 1]) < bound
    assert abs(np.corrcoef(x[:-1, 0], x[1:, 0])[0, 1]) < bound
    assert abs(np.corrcoef(x[:, 0], y[:, 0])[0, 1]) < bound


def test_noise_rows_are_a_function_of_key_and_step() -> None:
    from flutter_env.plant.noise import noise_rows, row_into

    whole = noise_rows(99, 0, np.empty((200, 3)))
    np.testing.assert_array_equal(noise_rows(99, 150, np.empty((50, 3))), whole[150:])
    assert not np.array_equal(noise_rows(100, 0, np.empty((200, 3))), whole)
    out = np.zeros(3)
    row_into(np.uint64(99), np.int64(17), out)  # (the compiled step's call: one row)
    np.testing.assert_array_equal(out, whole[17])


def test_noisy_episodes_draw_their_keys_after_the_starts_and_quiet_ones_none() -> None:
    from flutter_env.plant.starts import draw_block

    quiet = EnvConfig()
    noisy = EnvConfig(observation="sensors", obs_noise=0.01)
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    Uq, Zq, kq = draw_block(quiet, a)
    Un, Zn, kn = draw_block(noisy, b)
    np.testing.assert_array_equal(Uq, Un)  # the same starts: the keys come after them
    np.testing.assert_array_equal(Zq, Zn)
    assert not kq.any() and len(set(kn.tolist())) == len(kn)
    assert a.random() != b.random()  # (the noisy block took the keys from the generator)


def test_command_path_is_the_envs_actuator_path_and_refuses_faults() -> None:
    from flutter_env.errors import InvalidParameterError
    from flutter_env.plant.batch import CommandPath
    from flutter_env.plant.kernel import Kernel

    actuator = {"rate_limit": 0.5, "delay": 2}
    env = gym.make("TwoPlateWing-v0", actuator=actuator, flow_speed=1.0)
    path = CommandPath(Kernel(env.unwrapped.config), 1)
    env.reset(seed=3)
    actions = np.random.default_rng(0).uniform(-1.5, 1.5, (30, 4)).astype(np.float32)
    for k, a in enumerate(actions):
        cmd, v = path.step(a[None])
        _, _, _, _, info = env.step(a)
        np.testing.assert_array_equal(cmd[0], info["torque_command"])
        np.testing.assert_array_equal(v[0], info["torque"])  # (no lag: the applied torque is the input)
        newest_first = actions[max(k - 1, 0) : k + 1][::-1] if k else actions[:1]
        pending = path.pending()[0].reshape(2, 4)[: len(newest_first)]
        np.testing.assert_allclose(pending, env.unwrapped.config.max_torque * np.clip(newest_first, -1, 1), atol=1e-15)
    faulted = gym.make("TwoPlateWing-v0", faults={"actuator": "phi1", "kind": "stuck", "at": 1.0})
    with pytest.raises(InvalidParameterError, match="faults"):
        CommandPath(Kernel(faulted.unwrapped.config), 1)


def test_replace_keeps_a_uniform_noise_when_the_channels_change() -> None:
    """A noise given as one number is one number again for other channels; a noise per channel must be given anew."""
    cfg = EnvConfig(observation="sensors", obs_noise=0.01)
    gauges = cfg.replace(sensors=[{"type": "angle", "dof": "phi1"}, {"type": "angle", "dof": "phi2"}])
    assert gauges.obs_dim == 2 and np.all(gauges.obs_noise == 0.01)
    per_channel = EnvConfig(observation="sensors", obs_noise=[0.01, 0.02, 0.01, 0.01])
    assert np.array_equal(per_channel.replace(max_torque=0.1).obs_noise, [0.01, 0.02, 0.01, 0.01])
    with pytest.raises(InvalidParameterError, match="obs_noise"):
        per_channel.replace(sensors=[{"type": "angle", "dof": "phi1"}])
