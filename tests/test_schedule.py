"""The speed-scheduled linear policy: its basis, its features, an exact fit at the nodes, and the saved run."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.learning.distill import Dataset, fit_linear, load_linear
from agents.learning.schedule import Schedule, blend_rows

LOW, HIGH = 0.3, 0.6
TRACK = {"observation": "sensors", "obs_noise": 0.01, "flow_speed": [LOW, HIGH], "observe_flow_speed": True}


@pytest.mark.parametrize("basis", ["hat", "nearest"])
def test_at_a_node_only_that_nodes_function_is_on(basis: str) -> None:
    s = Schedule(basis, 4, LOW, HIGH)
    np.testing.assert_array_equal(s.values(s.nodes), np.eye(4))
    u = np.random.default_rng(0).uniform(LOW - 0.1, HIGH + 0.1, 50)
    b = s.values(u)
    assert b.shape == (50, 4) and np.all(b >= 0)
    np.testing.assert_allclose(b.sum(axis=1), 1.0)  # a blend of the nodes' gains
    np.testing.assert_array_equal(s.values([LOW - 1.0, HIGH + 1.0]), s.values([LOW, HIGH]))  # clamped


def test_the_polynomial_basis_and_the_features_layout() -> None:
    s = Schedule("poly", 3, LOW, HIGH)
    np.testing.assert_allclose(s.values([LOW, 0.45, HIGH]), [[1, -1, 1], [1, 0, 0], [1, 1, 1]], atol=1e-12)
    x = np.arange(10.0).reshape(2, 5)
    f = s.features(x, [LOW, HIGH])
    assert f.shape == (2, 15)
    np.testing.assert_allclose(f[1].reshape(5, 3), np.outer(x[1], [1, 1, 1]))
    np.testing.assert_allclose(f[0].reshape(5, 3), np.outer(x[0], [1, -1, 1]))


@pytest.mark.parametrize(
    ("value", "pattern"),
    [
        ({"basis": "spline"}, "basis must be one of"),
        ({"basis": "hat", "size": 1}, "size must be an integer in 2"),
        ({"size": 3, "low": 0.5}, "both low and high"),
        ({"low": 0.5, "high": 0.4}, "low must be < high"),
        ({"nodes": 3}, "unknown key"),
        ("hat", "must be a mapping"),
    ],
)
def test_bad_schedules_name_the_key(value: Any, pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        Schedule.parse(value)


def _write_config(tmp_path: Path, **entry: Any) -> Path:
    import yaml

    from agents.configs import config_path

    data = yaml.safe_load(Path(config_path(None, "ars.yml")).read_text())
    env = entry.pop("env_kwargs", TRACK)
    base = {
        **data["TwoPlateWing-v0"],
        **data["TwoPlateWing-v0/smoke"],
        "history": {"readings": 2, "actions": 1},
        "schedule": {"basis": "nearest", "size": 3},
        "policy_kwargs": {"state_scale": 4.5, "action_scale": 1.0},
        **entry,
    }
    path = tmp_path / "ars.yml"
    path.write_text(yaml.safe_dump({"TwoPlateWing-v0": base, "TwoPlateWing-v0/t": {"env_kwargs": env}}))
    return path


def test_the_config_key_is_ars_only_and_needs_an_observed_speed_range(tmp_path: Path) -> None:
    from agents.learning.config import load_config
    from agents.learning.train import train_run

    config = load_config(None, scenario="sensors-scheduled", algo="ars")
    assert config.schedule == {"basis": "nearest", "size": 11}
    assert config.to_dict()["schedule"] == config.schedule
    with pytest.raises(ValueError, match="schedule is a key of ARS"):
        ppo = load_config(None, scenario="smoke", algo="ppo").to_dict()
        type(config).from_dict({**ppo, "schedule": {"basis": "nearest", "size": 11}})
    for env, pattern in (
        ({"observation": "sensors"}, "flow speed in the observation"),
        ({"observation": "sensors", "observe_flow_speed": True}, "range of flow speeds"),
    ):
        path = _write_config(tmp_path, env_kwargs=env)
        with pytest.raises(ValueError, match=pattern):
            train_run(
                "ars", tmp_path / "bad", config=path, scenario="t", seed=0, timesteps=100, test_episodes=0, replace=True
            )


def _policy(basis: str, size: int) -> Any:
    from gymnasium import spaces

    from agents.learning.ars import ScaledLinearPolicy
    from agents.learning.memory import HistorySpec, history_space

    spec = HistorySpec(2, 1)  # 2 readings of 5 (4 accelerometers and u), 1 action of 4
    obs = spaces.Box(-np.inf, np.inf, (5,), dtype=np.float32)
    act = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
    speed = spec.reading_indices(5, 4)
    return ScaledLinearPolicy(
        history_space(spec, obs, act),
        act,
        state_scale=4.5,
        speed_indices=speed,
        action_indices=spec.action_indices(5, 4),
        schedule={"basis": basis, "size": size, "low": LOW, "high": HIGH},
        schedule_index=speed[0],
    )


@pytest.mark.parametrize("basis", ["hat", "nearest"])
def test_an_exact_fit_has_the_experts_gain_at_every_node_and_the_batched_rollout_agrees(basis: str) -> None:
    """An expert whose gain is a blend (by the same basis) of one gain per node is fitted exactly; the policy's gain
    at each node is then that node's, in the deployed forward pass and in ARS's batched rollout alike."""
    import torch

    policy = _policy(basis, 5)
    d = int(np.prod(policy.observation_space.shape))
    assert d == 14 and tuple(policy.action_net[0].weight.shape) == (4, 14 * 5)
    speed, used = policy.schedule_index, policy.input_scale.numpy() > 0
    nodes = policy.schedule.nodes
    rng = np.random.default_rng(1)
    gains = rng.normal(0, 0.1, (nodes.size, 4, d)) * used  # the expert's gain at each node (nothing on u)
    H = rng.normal(0, 0.05, (3000, d))
    H[:, policy.speed_indices] = rng.uniform(LOW, HIGH, (len(H), 1))
    G = np.einsum("nj,jad->nad", policy.schedule.values(H[:, speed]), gains)
    student = fit_linear(
        Dataset(H, np.einsum("nad,nd->na", G, H * used), np.zeros(len(H))), 1e-12, transform=policy.features
    )
    load_linear(policy, student)
    x = rng.normal(0, 0.05, (nodes.size, d))
    x[:, policy.speed_indices] = nodes[:, None]
    with torch.no_grad():
        deployed = policy(torch.as_tensor(x, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(deployed, np.einsum("nad,nd->na", gains, x * used), atol=1e-5)
    vector = torch.nn.utils.parameters_to_vector(policy.parameters()).detach().numpy()[None].astype(np.float64)
    batched = policy.batched_actions(policy.batched_gains(vector, np.zeros(len(x), dtype=int)), x)
    np.testing.assert_allclose(batched, np.clip(deployed, -1, 1), atol=1e-6)


def test_the_policy_saved_and_loaded_keeps_its_schedule_and_weights(tmp_path: Path) -> None:
    import torch

    from agents.learning.ars import ScaledLinearPolicy

    policy = _policy("nearest", 4)
    policy.load_from_vector(np.random.default_rng(3).normal(0, 0.1, policy.action_net[0].weight.numel()))
    policy.save(str(tmp_path / "policy.pth"))
    again = ScaledLinearPolicy.load(str(tmp_path / "policy.pth"))
    assert again.schedule == policy.schedule and again.schedule_index == policy.schedule_index
    x = torch.as_tensor(np.random.default_rng(4).normal(0, 0.05, (6, 14)), dtype=torch.float32)
    x[:, policy.speed_indices] = torch.linspace(LOW, HIGH, 6)[:, None]
    with torch.no_grad():
        np.testing.assert_array_equal(again(x).numpy(), policy(x).numpy())


def test_the_saved_run_acts_as_trained_and_sees_the_env_readings_only(tmp_path: Path) -> None:
    """A scheduled run (distilled, a few ARS steps) saved and loaded by policy_io: its input is the history of the
    env's own readings and actions (no state, no drawn parameters), and the loaded policy is the trained one."""
    import torch

    from agents.evaluation import rollout
    from agents.learning.distill import HistoryPolicy
    from agents.learning.memory import HistorySpec
    from agents.learning.policy_io import load_policy
    from agents.learning.train import train_run

    distill = {"expert": "lqg", "iterations": 0, "episodes": 4, "steps": 20}
    path = _write_config(tmp_path, distill=distill)
    run = tmp_path / "run"
    train_run("ars", run, config=path, scenario="t", seed=0, timesteps=400, test_episodes=0)
    policy = load_policy(run, which="final")
    inner = policy.model.policy
    cfg = policy.env_config
    assert cfg.observation == "sensors" and cfg.obs_dim == 5  # the 4 accelerometers and u
    assert inner.observation_space.shape == (HistorySpec(2, 1).size(cfg.obs_dim, cfg.n_act),)
    assert inner.schedule == Schedule("nearest", 3, LOW, HIGH)
    env = {**TRACK, "flow_speed": 0.45}
    mine = rollout(policy, episodes=3, seed=5, env_kwargs=env, max_steps=30, check_free_motion=False)

    class Trained:  # the loaded weights flown on their own history: the same episodes
        def act(self, h: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                return np.clip(inner(torch.as_tensor(h, dtype=torch.float32)).numpy(), -1, 1)

    theirs = rollout(
        HistoryPolicy(Trained(), HistorySpec(2, 1), cfg.obs_dim, cfg.n_act),
        episodes=3,
        seed=5,
        env_kwargs=env,
        max_steps=30,
        check_free_motion=False,
    )
    np.testing.assert_allclose(mine.cost, theirs.cost, rtol=1e-6)


# --- the time basis: the gain scheduled on the step in the episode -----------------------------------------------
def test_the_time_basis_is_one_hot_at_its_knots_linear_between_and_the_last_knots_after() -> None:
    s = Schedule("none", 1, time=(0, 1, 2, 4))
    np.testing.assert_array_equal(s.time_values([0, 1, 2, 4]), np.eye(4))
    np.testing.assert_allclose(s.time_values([3, 1.5]), [[0, 0, 0.5, 0.5], [0, 0.5, 0.5, 0]])
    np.testing.assert_array_equal(s.time_values([5, 500]), [[0, 0, 0, 1], [0, 0, 0, 1]])
    speed = Schedule("nearest", 3, LOW, HIGH, (0, 10))
    b = speed.values([LOW, HIGH], [0, 5])  # kron(b(u), c(t)): entry j * knots + i
    np.testing.assert_allclose(b, [[1, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0.5, 0.5]])
    assert speed.width == 6 and Schedule.parse(speed.to_dict()) == speed


@pytest.mark.parametrize(
    ("value", "pattern"),
    [
        ({"basis": "none", "time": {"knots": [0, 2, 1]}}, "time knots must be 2..64 increasing"),
        ({"basis": "none", "time": {"knots": [-1, 2]}}, "time knots must be 2..64 increasing"),
        ({"basis": "none", "time": [0, 1]}, "time must be a mapping"),
        ({"basis": "none", "size": 2}, "size must be an integer in 1..1"),
    ],
)
def test_bad_time_schedules_name_the_key(value: Any, pattern: str) -> None:
    with pytest.raises(ValueError, match=pattern):
        Schedule.parse(value)


def _timed_policy(knots: tuple[int, ...]) -> Any:
    from gymnasium import spaces

    from agents.learning.ars import ScaledLinearPolicy
    from agents.learning.memory import HistorySpec, history_space

    spec = HistorySpec(2, 1, clock=True)  # 2 readings of 4 accelerometers, 1 action of 4, the step count
    obs = spaces.Box(-np.inf, np.inf, (4,), dtype=np.float32)
    act = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
    return spec, ScaledLinearPolicy(
        history_space(spec, obs, act),
        act,
        state_scale=4.5,
        action_indices=spec.action_indices(4, 4),
        schedule={"basis": "none", "time": {"knots": list(knots)}},
        time_index=spec.clock_index(4, 4),
    )


def test_a_one_hot_time_basis_acts_with_the_weights_of_its_step_counted_since_the_reset() -> None:
    """Knots 0, 1, 2: the policy's gain at step ``t`` is the weights of knot ``min(t, 2)``, the step counted by the
    history from its episode's first reading and restarted with each episode (deployed and batched alike)."""
    import torch

    from agents.learning.distill import HistoryPolicy

    spec, policy = _timed_policy((0, 1, 2))
    d = int(np.prod(policy.observation_space.shape))
    assert d == 13 and tuple(policy.action_net[0].weight.shape) == (4, 13 * 3)
    rng = np.random.default_rng(0)
    policy.load_from_vector(rng.normal(0, 0.05, policy.action_net[0].weight.numel()))
    W = (
        policy.action_net[0].weight.detach().numpy().astype(np.float64).reshape(4, d, 3)
        * policy.input_scale.numpy()[None, :, None]
    )

    class Deployed:  # the policy flown on the history it is given
        def act(self, h: np.ndarray) -> np.ndarray:
            self.seen = h.copy()
            with torch.no_grad():
                return np.clip(policy(torch.as_tensor(h, dtype=torch.float32)).numpy().astype(np.float64), -1, 1)

    inner = Deployed()
    flown = HistoryPolicy(inner, spec, 4, 4)
    obs = rng.normal(0, 0.02, (6, 2, 4)).astype(np.float32)
    for t in range(6):
        start = np.array([t == 0, t in (0, 4)])  # row 1 starts a new episode at step 4
        action, _ = flown.predict(obs[t], episode_start=start)
        steps = np.array([t, t if t < 4 else t - 4])
        np.testing.assert_array_equal(inner.seen[:, -1], steps)  # the clock, reset with the episode
        expected = np.clip([W[:, :, min(s, 2)] @ h for s, h in zip(steps, inner.seen, strict=True)], -1, 1)
        np.testing.assert_allclose(action, expected, atol=1e-5)
        vector = torch.nn.utils.parameters_to_vector(policy.parameters()).detach().numpy()[None].astype(np.float64)
        batched = policy.batched_actions(policy.batched_gains(vector, np.zeros(2, dtype=int)), inner.seen)
        np.testing.assert_allclose(batched, expected, atol=1e-5)


@pytest.mark.parametrize("basis", ["nearest", "hat", "poly"])
def test_the_structured_fit_is_the_least_squares_fit_of_the_scheduled_features(basis: str) -> None:
    from agents.learning.distill import fit_kron

    rng = np.random.default_rng(2)
    s = Schedule(basis, 3, LOW, HIGH, (0, 2, 5))
    H = rng.normal(0, 1, (2000, 5))
    H[:, 3], H[:, 4] = rng.uniform(LOW, HIGH, 2000), rng.integers(0, 8, 2000)
    Y = rng.normal(0, 1, (2000, 2))
    keep = np.array([1.0, 1.0, 1.0, 0.0, 0.0])

    def factors(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return h * keep, s.values(h[:, 3], h[:, 4])

    data = Dataset(H, Y, np.zeros(len(H)))
    fast = fit_kron(data, factors, 1e-8)
    dense = fit_linear(data, 1e-8, transform=lambda h: s.features(h * keep, h[:, 3], h[:, 4]))
    np.testing.assert_allclose(fast.W, dense.W, atol=1e-10)
    np.testing.assert_allclose(fast.act(H[:50]), dense.act(H[:50]), atol=1e-6)  # float32 actions, other sum order


def test_a_time_schedule_needs_the_history_clock(tmp_path: Path) -> None:
    from agents.learning.train import train_run

    path = _write_config(tmp_path, schedule={"basis": "nearest", "size": 3, "time": {"knots": [0, 4]}})
    with pytest.raises(ValueError, match="schedule time needs the step count in the history"):
        train_run("ars", tmp_path / "bad", config=path, scenario="t", seed=0, timesteps=100, test_episodes=0)


def _sensor_tasks() -> Any:
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "scripts" / "sensor_tasks.py"
    spec = importlib.util.spec_from_file_location("sensor_tasks", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_clone_methods_read_the_size_of_the_none_basis_as_its_size_not_as_the_history() -> None:
    parse = _sensor_tasks().parse_clone
    assert parse("clone:none") == ("none", 1, 8, 2, {})  # the recorded row: one gain, 8 + 8, DAgger
    basis, size, k, rounds, options = parse("clone:none:1:16:0:expert=lqg-transient:t=log21:ridge=1e-6")
    assert (basis, size, k, rounds) == ("none", 1, 16, 0)
    assert options == {"expert": "lqg-transient", "t": "log21", "ridge": "1e-6"}
    assert parse("clone:nearest:11:16:0:t=log21")[:4] == ("nearest", 11, 16, 0)
    with pytest.raises(SystemExit, match="size 1"):
        parse("clone:none:16:0")  # (once read as 16 readings; now an error, not 16 rounds of 1 reading)


@pytest.mark.parametrize(
    ("basis", "size", "knots"), [("nearest", 11, (0, 1, 2, 4, 8, 999)), ("hat", 3, None), ("poly", 3, (0, 5))]
)
def test_the_batched_rollouts_blend_from_the_nonzero_basis_values_is_the_full_blend(
    basis: str, size: int, knots: Any
) -> None:
    s = Schedule(basis, size, LOW, HIGH, knots)
    rng = np.random.default_rng(3)
    n_cand, n_act, k, rows = 5, 2, 7, 40
    W = rng.normal(size=(n_cand, n_act, k * s.width))
    candidate = rng.integers(0, n_cand, rows)
    u = rng.uniform(LOW - 0.05, HIGH + 0.05, rows)
    t = rng.integers(0, 1200, rows) if knots is not None else None
    b = s.values(u, t)
    got = blend_rows(W, candidate, b, s.width)
    np.testing.assert_allclose(got, s.blend(W[candidate], b), rtol=1e-13, atol=1e-13)
    assert got.shape == (rows, n_act, k)
    with pytest.raises(ValueError, match="blend_rows needs W"):
        blend_rows(W, candidate, b[:, 1:], s.width)


def test_sensor_task_rows_recorded_by_runs_finishing_together_are_all_kept(tmp_path: Path) -> None:
    """Each run re-reads the results file under its lock when it writes: a run started before another one
    finished keeps the other's row (it once wrote back the rows it had read at its start)."""
    import json
    import threading

    record = _sensor_tasks().record
    path = tmp_path / "results.json"
    record(path, "sensors", "a", {"task": "sensors", "method": "a", "v": 1})
    threads = [
        threading.Thread(target=record, args=(path, "sensors", m, {"task": "sensors", "method": m, "v": 2}))
        for m in ("b", "c", "d", "a")
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    rows = {r["method"]: r for r in json.loads(path.read_text())}
    assert sorted(rows) == ["a", "b", "c", "d"]
    assert rows["a"]["v"] == 2 and rows["a"]["order"] == 0  # replaced in its place
