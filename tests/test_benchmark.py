"""Benchmark: metrics on trajectories with known answers, controllers, and an end-to-end run."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from agents.benchmark import load_benchmark
from agents.benchmark.controllers import TorqueLaw
from agents.benchmark.report import ROW_KEYS
from agents.controllers import OpenLoop
from agents.evaluation import EpisodeBatch, decay_rate, episode_metrics, rollout, settle_time
from flutter_env.analysis import flutter_speed
from flutter_env.params import PRESETS

ROOT = Path(__file__).resolve().parents[1]


def _batch(states: np.ndarray, torques: np.ndarray, terminated: np.ndarray, dt: float = 0.1,
           max_torque: float = 0.2) -> EpisodeBatch:  # fmt: skip
    T = torques.shape[0]
    steps = np.full(states.shape[1], T)
    cost = np.einsum("tnk,tnk->tn", states[:-1], states[:-1]) * dt
    return EpisodeBatch(states, torques, cost, np.zeros_like(cost), terminated, steps,
                        np.full(states.shape[1], 0.3), dt, 1.0, np.full(4, max_torque),
                        ("phi1", "phi2", "theta1", "theta2"))  # fmt: skip


def test_decay_rate_and_settle_time_of_a_pure_exponential() -> None:
    dt, rate = 0.1, 0.7
    t = np.arange(501) * dt
    norms = 0.05 * np.exp(-rate * t)
    assert decay_rate(norms, dt) == pytest.approx(rate, rel=1e-10)
    # |x| < 0.1 |x0| from t = ln(10)/rate on
    assert settle_time(norms, dt) == pytest.approx(math.ceil(np.log(10) / rate / dt) * dt, abs=dt)
    growing = 0.05 * np.exp(0.2 * t)
    assert decay_rate(growing, dt) == pytest.approx(-0.2, rel=1e-10)
    assert settle_time(growing, dt) == math.inf


def test_episode_metrics_on_known_trajectories() -> None:
    dt, T = 0.1, 400
    t = np.arange(T + 1) * dt
    x0 = np.zeros(8)
    x0[0], x0[2] = 0.03, 0.04
    decaying = x0[None, :] * np.exp(-0.5 * t)[:, None]
    growing = x0[None, :] * np.exp(0.01 * t)[:, None]
    states = np.stack([decaying, growing], axis=1)  # (T+1, 2, 8)
    torques = np.zeros((T, 2, 4))
    torques[:10, 0, 0] = 0.2  # at the limit for 10 of 400 steps of episode 0
    m = episode_metrics(_batch(states, torques, np.array([False, False])))
    assert m["stabilized_rate"] == 0.5 and m["diverged_rate"] == 0.0
    assert m["peak_angle"] == pytest.approx(0.04 * np.exp(0.01 * T * dt))
    assert m["saturated_fraction"] == pytest.approx(10 / 800)
    expected_cost = np.mean([np.sum(np.linalg.norm(s[:-1], axis=1) ** 2) * dt for s in (decaying, growing)])
    assert m["mean_cost"] == pytest.approx(expected_cost, rel=1e-12)
    ratio = episode_metrics(_batch(states, torques, np.array([False, False])),
                            reference_cost=np.array([1.0, 2.0]))["cost_ratio_vs_lqr"]  # fmt: skip
    costs = _batch(states, torques, np.array([False, False])).cost
    assert ratio == pytest.approx(np.mean(costs / [1.0, 2.0]))
    failed = episode_metrics(_batch(states[:, :1], torques[:, :1], np.array([True])))
    assert failed["stabilized_rate"] == 0.0 and failed["diverged_rate"] == 1.0


@pytest.mark.slow
def test_open_loop_above_flutter_is_never_stabilized() -> None:
    uf = flutter_speed(PRESETS["fig2"])
    for factor in (1.5, 2.0, 4.0):
        for scale in (0.05, 0.2):
            batch = rollout(OpenLoop(4), episodes=50, seed=2_000_000,
                            env_kwargs={"flow_speed": factor * uf, "init_scale": scale})  # fmt: skip
            assert episode_metrics(batch)["stabilized_rate"] == 0.0
    # ... also under turbulence; and an LQR rejecting the turbulence counts as stabilized
    gusty = {"flow_speed": 1.5 * uf, "gust": {"type": "dryden", "intensity": 0.01, "scale": 5.0}}
    assert episode_metrics(rollout(OpenLoop(4), episodes=50, seed=2_000_000, env_kwargs=gusty))[
        "stabilized_rate"] == 0.0
    import gymnasium as gym

    from agents.controllers.lqr import LQRController

    lqr = LQRController.from_env(gym.make("TwoPlateWing-v0", flow_speed=1.5 * uf))
    big = {**gusty, "init_scale": 0.2}
    assert episode_metrics(rollout(lqr, episodes=50, seed=2_000_000, env_kwargs=big))["stabilized_rate"] == 1.0
    # below u_f the structure damps itself, slowly (the bending mode decays at ~0.01 per unit time)
    below = rollout(OpenLoop(4), episodes=10, seed=3, env_kwargs={"flow_speed": 0.5 * uf, "episode_length": 500},
                    max_steps=5000)  # fmt: skip
    assert episode_metrics(below)["stabilized_rate"] == 1.0


def test_torque_law_keeps_the_trained_torques() -> None:
    class Const:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.full((len(obs), 4), 0.5, dtype=np.float32), state

    law = TorqueLaw(Const(), np.full(4, 0.2), np.full(4, 0.05))
    action, _ = law.predict(np.zeros((3, 9)))
    np.testing.assert_allclose(action, 1.0)  # 0.5 * 0.2 = 0.1 torque, clipped at 0.05
    law = TorqueLaw(Const(), np.full(4, 0.2), np.full(4, 10.0))
    np.testing.assert_allclose(law.predict(np.zeros((3, 9)))[0], 0.5 * 0.2 / 10.0, rtol=1e-6)


def test_benchmark_config_validation(tmp_path: Path) -> None:
    bset = load_benchmark(ROOT / "configs" / "benchmark.yml", "quick")
    assert bset.episodes >= 50 and bset.presets == ("fig2",)
    assert load_benchmark(ROOT / "configs" / "benchmark.yml", "full").presets == ("fig2", "fig3")
    path = tmp_path / "b.yml"
    path.write_text(yaml.safe_dump({"x": {"presets": ["fig2"], "speed_factors": [2], "max_torques": [0.2],
                                          "init_scales": [0.05], "bogus": 1}}))  # fmt: skip
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['bogus'\]"):
        load_benchmark(path, "x")
    with pytest.raises(ValueError, match="no benchmark set 'y'"):
        load_benchmark(path, "y")
    path.write_text(yaml.safe_dump({"x": {"presets": ["fig2"], "speed_factors": [-1], "max_torques": [0.2],
                                          "init_scales": [0.05]}}))  # fmt: skip
    with pytest.raises(ValueError, match="speed_factors entries must be numbers > 0"):
        load_benchmark(path, "x")


@pytest.mark.slow
def test_benchmark_end_to_end_on_a_tiny_set(tmp_path: Path) -> None:
    config = tmp_path / "bench.yml"
    config.write_text(yaml.safe_dump({"tiny": {
        "presets": ["fig2"], "speed_factors": [1.5, 4.0], "max_torques": [10.0, 0.05], "init_scales": [0.05],
        "gusts": [None, {"type": "dryden", "intensity": 0.01, "scale": 5.0}], "episodes": 3, "seed": 5,
        "schedule_points": 5,
        "ppo": {"config": str(ROOT / "configs" / "ppo.yml"), "scenario": "smoke", "timesteps": 256},
    }}))  # fmt: skip
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "agents", "benchmark", "--config", str(config), "--set",
                           "tiny", "--out", str(out), "--no-progress"],
                          capture_output=True, text=True, timeout=900, cwd=ROOT)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rows = json.loads((out / "results.json").read_text())
    assert len(rows) == 2 * 2 * 2 * 4  # speeds x torques x gusts x controllers
    for row in rows:
        for key in ROW_KEYS:
            assert key in row, key
        assert row["episodes"] == 3
    with (out / "results.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == len(rows)
    assert "| u/u_f |" in (out / "results.md").read_text()
    for name in ("time_histories_fig2.png", "eigenvalue_loci_fig2.png", "stabilized_rate_fig2.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    by = {(r["controller"], r["flow_speed_ratio"], r["max_torque"], r["gust"]): r for r in rows}
    # open loop above the flutter speed is never stabilized; the unsaturated LQR always is
    assert all(r["stabilized_rate"] == 0.0 for r in rows if r["controller"] == "open_loop")
    assert by[("lqr_scheduled", 4.0, 10.0, "none")]["stabilized_rate"] == 1.0
    assert by[("lqr_scheduled", 4.0, 10.0, "none")]["cost_ratio_vs_lqr"] == pytest.approx(1.0)
    assert by[("lqr_scheduled", 4.0, 10.0, "none")]["saturated_fraction"] == 0.0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["presets"]["fig2"]["closed_loop_flutter_speed"]["lqr_fixed"] > 4.0 * flutter_speed(PRESETS["fig2"])
    # a trained run can be reused instead of training again
    run = out / "ppo-fig2"
    again = subprocess.run([sys.executable, "-m", "agents", "benchmark", "--config", str(config), "--set",
                            "tiny", "--out", str(tmp_path / "out2"), "--ppo-run", f"fig2={run}", "--no-progress"],
                           capture_output=True, text=True, timeout=900, cwd=ROOT)  # fmt: skip
    assert again.returncode == 0, again.stderr
    rows2 = json.loads((tmp_path / "out2" / "results.json").read_text())
    assert [r["mean_cost"] for r in rows2] == [r["mean_cost"] for r in rows]
