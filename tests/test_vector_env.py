"""The native vector env equals N single envs (autoresets, partial resets, reset options) and follows VectorEnv
conventions; only public interfaces (``gymnasium.make``, ``gymnasium.make_vec``, the vector env class, info)."""

from __future__ import annotations

import pickle
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from flutter_env.env import TwoPlateWingEnv
from flutter_env.errors import InvalidParameterError
from flutter_env.vector_env import TwoPlateWingVectorEnv

DRYDEN = {"type": "dryden", "intensity": 0.02}
CONFIGS = {
    "default": {},
    "sampled_fragile": {"flow_speed": (0.2, 1.5), "angle_limit": 0.3},
    "noise_dryden": {"obs_noise": 0.01, "gust": DRYDEN, "init_scale": 0.2, "angle_limit": 0.5},
    "cosine_short": {
        "gust": {"type": "1-cosine", "amplitude": (-0.1, 0.1), "start": (0.0, 2.0), "length": 1.0},
        "episode_length": 20.0,
        "init_scale": (0.01, 0.3),
        "flow_speed": (0.2, 0.4),
    },
    "subset_weights": {
        "actuated": ("phi1", "theta1"),
        "Q": np.diag(np.arange(1.0, 9.0)),
        "R": [[0.2, 0.05], [0.05, 0.1]],
        "init_scale": 0.3,
    },
    "realistic": {
        "observation": "sensors",
        "obs_noise": 0.01,
        "init_scale": 0.2,
        "angle_limit": 0.5,
        "actuator": {"bandwidth": 8.0, "rate_limit": 0.5, "delay": 2},
        "gust": DRYDEN,
    },
    "sensors_mixed": {
        "observation": "sensors",
        "obs_noise": [0.0, 0.01, 0.02, 0.0, 0.001],
        "actuated": ("phi1", "theta2"),
        "sensors": [
            {"type": "accel", "plate": 2, "x": 0.1, "y": 0.5},
            {"type": "angle", "dof": "phi2"},
            {"type": "rate", "dof": "theta1"},
        ],
        "actuator": {"delay": 1},
        "observe_actuator": True,
        "flow_speed": (0.2, 0.6),
    },
    "uncertain_bias": {
        "uncertainty": {"k1": 0.2, "g1": [0.8, 1.2], "chi": 0.1, "c1": 0.5},
        "flow_speed": (0.2, 0.9),
        "flow_speed_bias": 0.05,
        "observe_flow_speed": True,
        "init_scale": 0.2,
        "angle_limit": 0.5,
    },
    "uncertain_accelerometers": {
        "observation": "sensors",
        "uncertainty": {"k1": 0.2, "chi": 0.1},
        "obs_noise": 0.01,
        "init_scale": 0.2,
        "angle_limit": 0.5,
    },
    "faults_angles": {
        "observation": "angles",
        "faults": {"actuator": "theta1", "kind": "stuck", "at": [0.5, 3.0]},
        "init_scale": 0.2,
        "angle_limit": 0.5,
        "actuator": {"rate_limit": 1.0},
    },
    "loss": {
        "faults": {"actuator": "phi1", "kind": "loss", "effectiveness": 0.3, "at": [0.0, 1.0]},
        "uncertainty": {"k2": 0.3},
        "episode_length": 20.0,
    },
    "nonlinear_stall": {
        "dynamics": "nonlinear",
        "lift": "stall",
        "stall_angle": 0.1,
        "observation": "angles",
        "actuator": {"delay": 1, "rate_limit": 1.0},
        "init_scale": 0.3,
        "angle_limit": 0.6,
    },
    "nonlinear_uncertain": {
        "dynamics": "nonlinear",
        "uncertainty": {"k1": 0.2},
        "cubic_stiffness": {"g1": 10.0},
        "aero": "quasi-steady",
        "flow_speed": (1.5, 2.5),
        "init_scale": 0.2,
        "angle_limit": 0.5,
        "substeps": 2,
        "obs_noise": 0.001,
    },
    "unsteady": {
        "aero": "unsteady",
        "unsteady": {"b1": 0.1, "downwash_x": 0.1},
        "observation": "sensors",
        "obs_noise": 0.01,
        "init_scale": 0.2,
        "angle_limit": 0.5,
        "actuator": {"bandwidth": 8.0, "rate_limit": 0.5, "delay": 2},
        "gust": DRYDEN,
        "uncertainty": {"k1": 0.2, "chi": 0.1},
        "flow_speed": (0.2, 0.9),
    },
    "unsteady_state": {"aero": "unsteady", "init_scale": 0.3, "flow_speed": 0.5},
    "nonlinear_unsteady": {
        "dynamics": "nonlinear",
        "aero": "unsteady",
        "unsteady": {"b1": 0.1, "downwash_x": 0.1},
        "lift": "stall",
        "stall_angle": 0.1,
        "observation": "sensors",
        "sensors": [{"type": "angle", "dof": "theta2"}, {"type": "rate", "dof": "phi1"}],
        "obs_noise": 0.01,
        "init_scale": 0.3,
        "angle_limit": 0.6,
        "flow_speed": 2.0,
        "substeps": 2,
    },
}
#: The equivalence runs: N sub-envs, episodes of EPISODE steps (so every sub-env autoresets), STEPS steps in all,
#: a partial reset with options before step RESET_AT.
N, SEED, EPISODE, STEPS, RESET_AT = 4, 11, 25, 80, 37
#: Configurations whose sub-envs terminate (not only truncate) within the run, as measured: the test asserts it,
#: so that the autoreset after a termination is exercised where it can be.
TERMINATING = (
    "sampled_fragile",
    "noise_dryden",
    "realistic",
    "faults_angles",
    "nonlinear_stall",
    "nonlinear_uncertain",
    "uncertain_accelerometers",
    "unsteady",
)


def _short(kw: dict[str, Any]) -> dict[str, Any]:
    """The configuration with episodes of EPISODE steps (an ``episode_length`` kept, agreeing with the limit)."""
    kw = dict(kw)
    if "episode_length" in kw:
        kw["episode_length"] = EPISODE * kw.get("dt", 0.1)
    return {**kw, "max_episode_steps": EPISODE}


def _reset_options(kw: dict[str, Any], first_params: list[Any]) -> list[dict[str, Any]]:
    """Per sub-env options of the partial reset: a state, a flow speed (inside a sampled range; none for a
    fixed observed speed), and another sub-env's first wing where the wing is drawn."""
    opts: list[dict[str, Any]] = []
    u = kw.get("flow_speed")
    for i in range(N):
        o: dict[str, Any] = {"state": 0.01 * (i + 1) * np.array([1.0, -1.0, 0.5, -0.5, 0.0, 0.2, 0.0, -0.2])}
        if isinstance(u, tuple):
            o["flow_speed"] = u[0] + (i + 1) / (N + 1) * (u[1] - u[0])
        elif not kw.get("observe_flow_speed"):
            o["flow_speed"] = 0.3 + 0.05 * i
        if kw.get("uncertainty"):
            o["params"] = first_params[(i + 1) % N]
        opts.append(o)
    return opts


def _assert_info(vinfo: dict[str, Any], info: dict[str, Any], i: int, where: str) -> None:
    """Sub-env ``i`` of the vector env's info is the single env's info (and marked present)."""
    for key, value in info.items():
        assert key in vinfo and vinfo[f"_{key}"][i], f"{where}: info[{key!r}] missing for sub-env {i}"
        got = vinfo[key][i] if not isinstance(value, dict) else {k: vinfo[key][k][i] for k in value}
        if isinstance(value, dict):  # the fault
            assert got == value, f"{where}: info[{key!r}] {got} != {value}"
        elif key == "params":
            assert got == value, f"{where}: info['params'] {got} != {value}"
        else:
            np.testing.assert_allclose(got, value, rtol=1e-12, atol=1e-13, err_msg=f"{where}: info[{key!r}]")


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_vector_env_equals_single_envs(name: str) -> None:
    """Every sub-env is the single env seeded ``seed + i``: observations exactly, rewards, states and every
    info entry to rounding (1e-12), the same flags, through next-step autoresets after terminations and
    truncations and a partial reset with per-sub-env options (state, flow speed, wing)."""
    kw = _short(CONFIGS[name])
    envs = gym.make_vec("TwoPlateWing-v0", num_envs=N, vectorization_mode="vector_entry_point", **kw)
    assert isinstance(envs, TwoPlateWingVectorEnv)
    singles = [gym.make("TwoPlateWing-v0", **kw) for _ in range(N)]
    vobs, vinfo = envs.reset(seed=SEED)
    first_params = []
    for i, env in enumerate(singles):
        obs, info = env.reset(seed=SEED + i)
        np.testing.assert_array_equal(vobs[i], obs, err_msg=f"first reset, sub-env {i}")
        _assert_info(vinfo, info, i, "first reset")
        first_params.append(info.get("params"))
    rng = np.random.default_rng(0)
    pending = [False] * N
    counts = {"terminated": 0, "truncated": 0, "autoreset": 0}
    n_act = envs.single_action_space.shape[0]
    last = [vobs[i].copy() for i in range(N)]
    for k in range(STEPS):
        if k == RESET_AT:  # a partial reset with options: the kept sub-envs go on untouched
            mask = np.arange(N) % 2 == 0
            opts = _reset_options(kw, first_params)
            batched = {key: [o[key] for o in opts] for key in opts[0]}
            vobs, vinfo = envs.reset(options={"reset_mask": mask, **batched})
            for i, env in enumerate(singles):
                if mask[i]:
                    obs, info = env.reset(options=opts[i])
                    np.testing.assert_array_equal(vobs[i], obs, err_msg=f"partial reset before step {k}, sub-env {i}")
                    _assert_info(vinfo, info, i, f"partial reset before step {k}")
                    pending[i] = False
                else:
                    np.testing.assert_array_equal(vobs[i], last[i])
                    assert not vinfo["_state"][i]
        actions = rng.uniform(-1.5, 1.5, (N, n_act)).astype(np.float32)
        vobs, vrew, vterm, vtrunc, vinfo = envs.step(actions)
        for i, env in enumerate(singles):
            where = f"step {k}, sub-env {i}"
            if pending[i]:  # next-step autoreset
                obs, info = env.reset()
                reward, terminated, truncated = 0.0, False, False
                assert not vinfo["_state_cost"][i]
                counts["autoreset"] += 1
            else:
                obs, reward, terminated, truncated, info = env.step(actions[i])
                counts["terminated"] += terminated
                counts["truncated"] += truncated
            _assert_info(vinfo, info, i, where)
            pending[i] = terminated or truncated
            np.testing.assert_array_equal(vobs[i], obs, err_msg=where)
            assert abs(vrew[i] - reward) <= 1e-12, where
            assert (bool(vterm[i]), bool(vtrunc[i])) == (terminated, truncated), where
            np.testing.assert_allclose(vinfo["state"][i], env.unwrapped.state, rtol=0, atol=1e-12, err_msg=where)
            last[i] = obs
    assert counts["truncated"] > 0 and counts["autoreset"] >= N
    if name in TERMINATING:
        assert counts["terminated"] > 0, counts


def test_vector_env_spaces_and_types() -> None:
    envs = gym.make_vec("TwoPlateWing-v0", num_envs=3, vectorization_mode="vector_entry_point", flow_speed=(0.2, 0.4))
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    assert envs.action_space.shape == (3, 4) and envs.observation_space.shape == (3, 9)
    obs, _ = envs.reset(seed=0)
    assert obs.dtype == np.float32 and envs.observation_space.contains(obs)
    obs2, rew, term, trunc, _ = envs.step(envs.action_space.sample())
    assert rew.dtype == np.float64 and term.dtype == trunc.dtype == np.bool_
    assert not np.shares_memory(obs, obs2)
    assert envs.max_episode_steps == 1000


def test_reset_mask_and_per_env_options() -> None:
    envs = TwoPlateWingVectorEnv(3)
    x0 = np.zeros((3, 8))
    x0[:, 0] = [0.01, 0.02, 0.03]
    obs, _ = envs.reset(seed=0, options={"state": x0, "flow_speed": [0.3, 0.5, 0.7]})
    np.testing.assert_array_equal(obs[:, 0], np.float32(x0[:, 0]))
    np.testing.assert_array_equal(envs.flow_speeds, [0.3, 0.5, 0.7])
    for _ in range(5):
        envs.step(np.zeros((3, 4)))
    before = envs.states
    obs, info = envs.reset(options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(envs.states[[0, 2]], before[[0, 2]])
    assert info["_state"].tolist() == [False, True, False]
    assert envs.flow_speeds[1] == 0.3 and envs.flow_speeds[2] == 0.7


def test_vector_env_errors() -> None:
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1"):
        TwoPlateWingVectorEnv(0)
    with pytest.raises(ValueError, match="max_episode_steps = 1000; give one of the two"):
        TwoPlateWingVectorEnv(2, max_episode_steps=1000, dt=0.05, episode_length=100.0)
    with pytest.raises(TypeError, match="bogus"):
        gym.make_vec("TwoPlateWing-v0", num_envs=2, vectorization_mode="vector_entry_point", bogus=1)
    envs = TwoPlateWingVectorEnv(2)
    with pytest.raises(gym.error.ResetNeeded):
        envs.step(np.zeros((2, 4)))
    with pytest.raises(gym.error.ResetNeeded, match="first reset"):
        envs.reset(options={"reset_mask": np.array([True, False])})
    envs.reset(seed=1)
    with pytest.raises(ValueError, match=r"shape \(2, 4\)"):
        envs.step(np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"not for sub-environment\(s\) \[1\]"):
        envs.step(np.array([[0, 0, 0, 0], [0, np.nan, 0, 0]]))
    for dtype in (np.float32, np.float16):  # (finiteness by exponent bits; float16 with numpy)
        with pytest.raises(ValueError, match=r"not for sub-environment\(s\) \[0\]"):
            envs.step(np.array([[0, 0, 0, -np.inf], [0, 0, 0, 0]], dtype=dtype))
        envs.step(np.full((2, 4), np.finfo(dtype).max, dtype=dtype))  # (large but finite: clipped)
    with pytest.raises(ValueError, match="unknown reset option"):
        envs.reset(options={"seed": 3})
    with pytest.raises(ValueError, match=r"options\['state'\] must have shape"):
        envs.reset(options={"state": np.zeros((3, 8))})


def test_vector_env_pickles_and_renders() -> None:
    envs = TwoPlateWingVectorEnv(2, render_mode="rgb_array", obs_noise=0.01)
    envs.reset(seed=3)
    for _ in range(10):
        envs.step(np.full((2, 4), 0.3))
    clone = pickle.loads(pickle.dumps(envs))
    a = np.random.default_rng(0).uniform(-1, 1, (2, 4))
    np.testing.assert_array_equal(envs.step(a)[0], clone.step(a)[0])
    for _ in range(120):  # past the next refill of the noise rows (every 64 steps)
        np.testing.assert_array_equal(envs.step(0.1 * a)[0], clone.step(0.1 * a)[0])
    frames = envs.render()
    assert len(frames) == 2 and frames[0].shape == (400, 640, 3) and frames[0].dtype == np.uint8
    envs.close()


def test_reset_speeds_of_a_dryden_env_give_each_wing_its_own_filter() -> None:
    # a fixed-speed Dryden env shares one filter; a reset option with other speeds must not use it
    kw = {"gust": {"type": "dryden", "intensity": 0.05}, "init_scale": 0.01}
    envs = TwoPlateWingVectorEnv(3, **kw)
    speeds = [0.2, 0.3, 0.45]
    envs.reset(seed=4, options={"flow_speed": speeds})
    singles = [gym.make("TwoPlateWing-v0", **kw) for _ in range(3)]
    for i, env in enumerate(singles):
        env.reset(seed=4 + i, options={"flow_speed": speeds[i]})
    for _ in range(30):
        _, _, _, _, vinfo = envs.step(np.zeros((3, 4)))
        for i, env in enumerate(singles):
            _, _, _, _, info = env.step(np.zeros(4))
            assert abs(vinfo["gust"][i] - info["gust"]) <= 1e-15
            np.testing.assert_allclose(vinfo["state"][i], info["state"], rtol=0, atol=1e-14)


def test_prefetched_episodes_are_the_single_envs_episodes_across_reseeds() -> None:
    # the next episodes of drawn wings are built ahead in batches; whatever the reseeds, sub-env i
    # flies the wings the single env seeded seed + i draws, episode after episode
    kw = {"uncertainty": {"k1": 0.3, "g1": 0.2}, "flow_speed": (0.2, 0.5), "episode_length": 0.5}
    N = 4
    envs = TwoPlateWingVectorEnv(N, **kw)
    single = TwoPlateWingEnv(**kw)
    for seed in (1, 2, 1):
        _, info = envs.reset(seed=seed)
        seen = [[p] for p in info["params"]]
        for k in range(14):  # 5-step episodes: two autoresets of every sub-env
            _, _, _, _, info = envs.step(np.zeros((N, 4)))
            if k == 6:  # a partial reset on the way
                _, info = envs.reset(options={"reset_mask": np.array([True, False, True, False])})
            if "_params" in info:
                for i in np.flatnonzero(info["_params"]):
                    seen[i].append(info["params"][i])
        for i in range(N):
            _, sinfo = single.reset(seed=seed + i)
            draws = [sinfo["params"]] + [single.reset()[1]["params"] for _ in range(len(seen[i]) - 1)]
            assert seen[i] == draws


@pytest.mark.parametrize(
    "kw", [{"obs_noise": 0.01}, {"obs_noise": 0.01, "observe_flow_speed": True, "flow_speed": (0.2, 0.5)}]
)
def test_noisy_vector_observations_are_clipped_to_the_box(kw: dict) -> None:
    envs = TwoPlateWingVectorEnv(3, **kw)
    x0 = np.zeros((3, 8))
    x0[1, 4] = 500.0  # beyond the observation bound of 100
    x0[2, 5] = -99.999  # inside, but noise may carry it out
    obs, _ = envs.reset(seed=0, options={"state": x0})
    assert envs.observation_space.contains(obs) and obs[1, 4] == 100.0
    for _ in range(3):
        obs, *_ = envs.step(np.zeros((3, 4)))
        assert envs.observation_space.contains(obs)


def test_params_info_is_batched_as_sync_vector_env_batches_it() -> None:
    """``info["params"]`` holds the new episodes' wings under ``_params`` and ``None`` elsewhere, entry for
    entry what ``SyncVectorEnv`` of the single envs gives (autoresets, a partial reset)."""
    kw = {"uncertainty": {"k1": 0.3}, "flow_speed": (0.2, 0.5), "max_episode_steps": 3}
    N = 4
    envs = gym.make_vec("TwoPlateWing-v0", num_envs=N, vectorization_mode="vector_entry_point", **kw)
    sync = gym.vector.SyncVectorEnv([lambda: gym.make("TwoPlateWing-v0", **kw) for _ in range(N)])
    infos = [envs.reset(seed=5)[1], sync.reset(seed=5)[1]]
    seen_none = 0
    for k in range(8):
        actions = np.zeros((N, 4))
        if k == 4:  # a partial reset: the kept sub-envs have no new wing
            mask = np.array([True, False, False, True])
            infos = [envs.reset(options={"reset_mask": mask})[1], sync.reset(options={"reset_mask": mask})[1]]
        else:
            infos = [envs.step(actions)[4], sync.step(actions)[4]]
        (v, s) = infos
        assert ("params" in v) == ("params" in s)
        if "params" not in v:
            continue
        np.testing.assert_array_equal(v["_params"], s["_params"])
        assert list(v["params"]) == list(s["params"])
        assert all((p is None) != m for p, m in zip(v["params"], v["_params"], strict=True))
        seen_none += int((~v["_params"]).sum())
    assert seen_none > 0


@pytest.mark.parametrize("N", [1, 3])
def test_per_episode_plants_run_past_the_random_blocks(N: int) -> None:
    # every sub-env reaches a block boundary (64 episodes) at once: 1-step episodes, then plain resets
    kw = {"flow_speed": (0.2, 0.5), "uncertainty": {"k1": 0.3}, "episode_length": 0.1}
    envs = TwoPlateWingVectorEnv(N, **kw)
    _, info = envs.reset(seed=0)
    seen = [[(info["flow_speed"][i], info["params"][i])] for i in range(N)]
    for _ in range(140):  # a step that truncates, then the autoreset: 70 episodes
        _, _, _, _, info = envs.step(np.zeros((N, 4)))
        for i in np.flatnonzero(info.get("_params", np.zeros(N, bool))):
            seen[i].append((info["flow_speed"][i], info["params"][i]))
    for _ in range(70):
        _, info = envs.reset()
        for i in range(N):
            seen[i].append((info["flow_speed"][i], info["params"][i]))
    assert all(len(s) == 141 for s in seen)
    single = TwoPlateWingEnv(**kw)
    for i in range(N):
        _, sinfo = single.reset(seed=i)
        want = [(sinfo["flow_speed"], sinfo["params"])]
        for _ in range(140):
            _, sinfo = single.reset()
            want.append((sinfo["flow_speed"], sinfo["params"]))
        assert seen[i] == want


SENSORS_LAG = {"observation": "sensors", "obs_noise": 0.01, "actuator": {"bandwidth": 20.0, "delay": 1}}


@pytest.mark.parametrize(("n", "kw", "width"), [(8191, {}, 2730), (2890, SENSORS_LAG, 963)])
def test_every_wing_of_a_large_batch_steps_as_its_single_env(n: int, kw: dict, width: int) -> None:
    """A large batch steps its wings in blocks of columns (``width`` wide: 3 blocks of the largest width plus one
    column, the case where a block could end up a single column); the wings on either side of each block's edge,
    and the first and last, are those of their single envs."""
    envs = TwoPlateWingVectorEnv(n, **kw)
    envs.reset(seed=3)
    picked = sorted({0, n - 1} | {j * width + d for j in (1, 2, 3) for d in (-1, 0) if j * width + d < n})
    singles = {i: gym.make("TwoPlateWing-v0", **kw) for i in picked}
    for i, env in singles.items():
        env.reset(seed=3 + i)
    rng = np.random.default_rng(1)
    for k in range(5):
        actions = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        vobs, vrew, _, _, vinfo = envs.step(actions)
        for i, env in singles.items():
            obs, reward, *_ = env.step(actions[i])
            np.testing.assert_array_equal(vobs[i], obs, err_msg=f"step {k}, wing {i}")
            assert abs(vrew[i] - reward) <= 1e-12
            np.testing.assert_allclose(vinfo["state"][i], env.unwrapped.state, rtol=0, atol=1e-12)


def test_the_action_of_an_autoresetting_sub_env_is_ignored_even_if_not_finite() -> None:
    """NEXT_STEP autoreset: the step after an episode's end resets that sub-environment and ignores its
    action (SyncVectorEnv does); a NaN there raised. A NaN of a stepping sub-environment still raises."""
    envs = TwoPlateWingVectorEnv(2, max_episode_steps=2)
    envs.reset(seed=0)
    for _ in range(2):
        envs.step(np.zeros((2, 4)))
    nan = np.array([[np.nan] * 4, [0.0] * 4])
    obs, reward, terminated, truncated, _ = envs.step(nan)  # both sub-envs reset at this step
    assert not truncated.any()
    assert np.isfinite(obs).all() and reward.tolist() == [0.0, 0.0] and not terminated.any()
    with pytest.raises(InvalidParameterError, match=r"not for sub-environment\(s\) \[0\]"):
        envs.step(nan)
