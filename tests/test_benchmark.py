"""Benchmark v2: metrics, sets validated up front, the results store, resume after SIGINT and SIGKILL."""

from __future__ import annotations

import json
import os
import shlex
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from processes import default_sigint

from agents.benchmark import load_benchmark
from agents.benchmark.report import build_summary, write_reports
from agents.benchmark.store import ResultsStore
from agents.controllers import LQRController, OpenLoop
from agents.evaluation import EpisodeBatch, decay_rate, episode_metrics, rollout, settle_time
from flutter_env.plant.config import EnvConfig

TINY = """
tracks:
  ideal: {env: {}}
  noisy: {env: {obs_noise: 0.01}, grid: {speed_factors: [3.0]}}
sets:
  t:
    tracks: [ideal, noisy]
    controllers: [open_loop, lqr_fixed, lqr]
    episodes: 12
    grid: {speed_factors: [1.5, 4.0], max_torques: [0.2], init_scales: [0.05]}
"""


def test_decay_rate_and_settle_time_of_a_pure_exponential() -> None:
    t = np.arange(200) * 0.1
    norms = np.exp(-0.5 * t)
    assert decay_rate(norms, 0.1) == pytest.approx(0.5, rel=1e-9)
    assert settle_time(norms, 0.1) == pytest.approx(np.log(10) / 0.5, abs=0.11)
    assert settle_time(np.ones(5), 0.1) == float("inf")


def test_episode_metrics_on_known_trajectories() -> None:
    T, N = 10, 2
    states = np.zeros((T + 1, N, 8))
    states[:, 0, 0] = 0.1 * 0.5 ** np.arange(T + 1)  # decays
    states[:, 1, 0] = 0.1  # stays
    torques = np.zeros((T, N, 4))
    torques[:, 0, 0] = 0.2  # saturated all the time at max_torque 0.2
    cost = np.ones((T, N))
    batch = EpisodeBatch(
        states,
        torques,
        cost,
        0 * cost,
        np.zeros(N, bool),
        np.full(N, T),
        np.full(N, 0.3),
        0.1,
        1.0,
        np.full(4, 0.2),
        ("phi1", "phi2", "theta1", "theta2"),
    )
    m = episode_metrics(batch, reference_cost=np.array([5.0, 20.0]))
    assert m["stabilized_rate"] == 0.5 and m["diverged_rate"] == 0.0
    assert m["cost_ratio_vs_lqr"] == pytest.approx(np.mean([10 / 5, 10 / 20]))
    assert m["total_cost_ratio"] == pytest.approx(20 / 25)
    assert m["saturated_fraction"] == pytest.approx(0.5)
    assert m["peak_angle"] == pytest.approx(0.1)


def test_open_loop_above_flutter_is_never_stabilized_and_lqr_always() -> None:
    kw = {"flow_speed": 0.6}
    batch = rollout(OpenLoop(4), episodes=8, seed=1, env_kwargs=kw)
    assert episode_metrics(batch)["stabilized_rate"] == 0.0
    lqr = LQRController.from_env(EnvConfig(**kw))
    assert episode_metrics(rollout(lqr, episodes=8, seed=1, env_kwargs=kw))["stabilized_rate"] == 1.0


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("tracks: {}\nsets: {}", "no benchmark set 'q'"),
        ("tracks: {a: {env: {}}}\nsets: {q: {tracks: a}}", r"sets.q.tracks must be a non-empty list"),
        ("tracks: {a: {env: {}}}\nsets: {q: {tracks: [b]}}", r"unknown track\(s\) \['b'\]"),
        (
            "tracks: {a: {env: {}}}\nsets: {q: {tracks: [a], grid: {speed_factors: [2, 2], max_torques: [0.2], "
            "init_scales: [0.05]}}}",
            r"tracks.a.grid.speed_factors must not repeat a value",
        ),
        (
            "tracks: {a: {env: {}}}\nsets: {q: {tracks: [a], grid: {max_torques: [0.2], init_scales: [0.05]}}}",
            r"the grid needs 'speed_factors'",
        ),
        (
            "tracks: {a: {env: {flow_speed: 0.5}}}\nsets: {q: {tracks: [a], grid: {speed_factors: [2], max_torques: "
            "[0.2], init_scales: [0.05]}}}",
            r"env key 'flow_speed' is set by the scenario grid",
        ),
        (
            "tracks: {a: {env: {dt: -1}}}\nsets: {q: {tracks: [a], grid: {speed_factors: [2], max_torques: [0.2], "
            "init_scales: [0.05]}}}",
            r"tracks.a: dt must be >= 0.0001",
        ),
        ("tracks: {a: {env: {}}}\nsets: {q: {tracks: [a], controllers: [dqn]}}", r"controllers: unknown \['dqn'\]"),
        (
            "tracks: {a: {env: {}}}\nsets: {q: {tracks: [a], controllers: [ppo], learning: {ppo: {timesteps: -3}}, "
            "grid: {speed_factors: [2], max_torques: [0.2], init_scales: [0.05]}}}",
            r"learning.ppo.timesteps",
        ),
        ("tracks: {a: {env: {}}}\nsets: {q: {tracks: [a], seeds: [0, 0]}}", "seeds must be a list of distinct"),
        (
            "tracks: {a: {env: {}}}\nsets: {q: {tracks: [a], controllers: [sac], learning: {sac: {scenario: nope}}, "
            "grid: {speed_factors: [2], max_torques: [0.2], init_scales: [0.05]}}}",
            r"learning.sac: .*nope",
        ),
        (
            "tracks: {a: {env: {}}}\nsets: {q: {tracks: [a], controllers: [ars], learning: {ars: {tracks: {b: {}}}}, "
            "grid: {speed_factors: [2], max_torques: [0.2], init_scales: [0.05]}}}",
            r"learning.ars.tracks: \['b'\] not among the set's tracks",
        ),
        (
            "tracks: {a: {env: {}}}\nsets: {q: {tracks: [a], controllers: [ars], learning: {ars: {tracks: "
            "{a: {scenario: nope}}}}, grid: {speed_factors: [2], max_torques: [0.2], init_scales: [0.05]}}}",
            r"learning.ars.tracks.a: .*nope",
        ),
        (
            "tracks: {a: {env: {}, lqr_design_factor: -1}}\nsets: {q: {tracks: [a], grid: {speed_factors: [2], "
            "max_torques: [0.2], init_scales: [0.05]}}}",
            r"tracks.a.lqr_design_factor entries must be numbers > 0",
        ),
        (
            "tracks: {a: {env: {}}}\nsets: {q: {tracks: [a], test_split: {speed_factors: [3, 5]}, grid: "
            "{speed_factors: [2, 4], max_torques: [0.2], init_scales: [0.05]}}}",
            r"the set's test_split \(track a\).speed_factors: \[3.0\] lie within the training range 2-4 u_f",
        ),
        (
            "tracks: {a: {env: {}, test_split: {spread_scale: 2}}}\nsets: {q: {tracks: [a], grid: {speed_factors: "
            "[2], max_torques: [0.2], init_scales: [0.05]}}}",
            r"tracks.a.test_split: the test split equals the training split",
        ),
        (
            "tracks: {a: {env: {}, test_split: {speed_factors: [5], spread_scale: 0.5}}}\nsets: {q: {tracks: [a], "
            "grid: {speed_factors: [2], max_torques: [0.2], init_scales: [0.05]}}}",
            r"tracks.a.test_split.spread_scale must be a number in \[1, 10\], got 0.5",
        ),
        (
            "tracks: {a: {env: {}, test_split: {speeds: [5]}}}\nsets: {q: {tracks: [a], grid: {speed_factors: [2], "
            "max_torques: [0.2], init_scales: [0.05]}}}",
            r"tracks.a.test_split: unknown key\(s\) \['speeds'\]",
        ),
        (
            "tracks: {a: {env: {}, test_split: {env: {obs_noise: -1}}}}\nsets: {q: {tracks: [a], grid: "
            "{speed_factors: [2], max_torques: [0.2], init_scales: [0.05]}}}",
            r"tracks.a.test_split: obs_noise",
        ),
    ],
)
def test_benchmark_sets_are_validated_before_anything_runs(tmp_path: Path, text: str, pattern: str) -> None:
    path = tmp_path / "b.yml"
    path.write_text(text)
    with pytest.raises(ValueError, match=pattern):
        load_benchmark(path, "q")


def test_the_shipped_sets_load() -> None:
    for name in ("quick", "classical", "learned-nonlinear", "unsteady", "full"):
        bset = load_benchmark(None, name)
        assert bset.tracks and all(t.scenarios() for t in bset.tracks)
    full = load_benchmark(None, "full")
    assert {t.name for t in full.tracks} == {
        "ideal",
        "sensors",
        "actuator",
        "uncertain",
        "gust",
        "coupled",
        "realistic",
        "unsteady",
        "nonlinear",
    }
    coupled = next(t for t in full.tracks if t.name == "coupled")
    assert coupled.flutter_speed == pytest.approx(2.7588489818, abs=1e-8)  # its own lift law's u_f
    unsteady = next(t for t in full.tracks if t.name == "unsteady")
    assert unsteady.flutter_speed == pytest.approx(3.0310183646, abs=1e-8)
    # coupled's fixed LQR is designed below its divergence (1.025 u_f), unsteady's within its own grid (1-1.4
    # u_f, above its divergence at 0.93 u_f), the other tracks' at the set's 2 u_f
    assert full.design_factor(coupled) == 1.01 and full.lqr_design_factor == 2.0
    assert full.design_factor(unsteady) == 1.2 and unsteady.speed_factors == (1.0, 1.2, 1.4)
    assert {full.design_factor(t) for t in full.tracks if t.name not in ("coupled", "unsteady")} == {2.0}


def test_the_transient_filter_lqg_is_a_benchmark_row_and_beats_the_steady_one_on_sensors() -> None:
    """Both filters stabilize the sensors track's episodes; the transient one, the optimal linear
    estimator from the initial distribution, costs less on the same episodes (about 0.7 at 2 u_f)."""
    from agents.benchmark.controllers import classical

    bset = load_benchmark(None, "quick")
    assert "lqg_transient" in bset.controllers
    track = next(t for t in bset.tracks if t.name == "sensors")
    sc = next(s for s in track.scenarios() if s.factor == 2.0)
    cost = {}
    for name in ("lqg", "lqg_transient"):
        batch = rollout(classical(name, track, sc, bset), episodes=16, seed=7, env_kwargs=track.env_kwargs(sc))
        assert episode_metrics(batch)["stabilized_rate"] == 1.0, name
        cost[name] = batch.cost.sum()
    assert cost["lqg_transient"] < 0.9 * cost["lqg"]


def test_a_tracks_flutter_speed_uses_its_own_lag_constants(tmp_path: Path) -> None:
    """Fast lags (phi -> 1 at once) give the quasi-steady u_f; Jones' constants the unsteady one."""
    path = tmp_path / "b.yml"
    grid = "grid: {speed_factors: [1.5], max_torques: [0.2], init_scales: [0.05]}"
    path.write_text(
        "tracks: {jones: {env: {aero: unsteady}}, fast: {env: {aero: unsteady, unsteady: {b1: 1.0e4, b2: 1.0e4}}},"
        f" qs: {{env: {{aero: quasi-steady}}}}}}\nsets: {{q: {{tracks: [jones, fast, qs], {grid}}}}}"
    )
    u_f = {t.name: t.flutter_speed for t in load_benchmark(path, "q").tracks}
    assert u_f["fast"] == pytest.approx(u_f["qs"], rel=1e-3) and u_f["jones"] > 1.05 * u_f["qs"]


def test_a_track_can_have_its_own_learning_scenario(tmp_path: Path) -> None:
    path = tmp_path / "b.yml"
    path.write_text(
        "tracks: {a: {env: {}}, s: {env: {observation: sensors}}}\nsets: {q: {tracks: [a, s], controllers: [ars], "
        "learning: {ars: {timesteps: 1000, tracks: {s: {scenario: sensors-scheduled}}}}, "
        "grid: {speed_factors: [2, 3], max_torques: [0.2], init_scales: [0.05]}}}"
    )
    bset = load_benchmark(path, "q")
    assert bset.learning_spec("ars", "a") == {"timesteps": 1000}
    assert bset.learning_spec("ars", "s") == {"timesteps": 1000, "scenario": "sensors-scheduled"}


def test_lqr_fixed_is_designed_at_the_tracks_factor_and_a_changed_factor_is_no_resume(tmp_path: Path) -> None:
    from agents.benchmark.controllers import classical
    from agents.benchmark.run import run_benchmark

    path = tmp_path / "b.yml"
    path.write_text(
        TINY.replace("noisy: {env: {obs_noise: 0.01},", "noisy: {env: {obs_noise: 0.01}, lqr_design_factor: 3.0,")
    )
    bset = load_benchmark(path, "t")
    ideal, noisy = bset.tracks
    for track, factor in ((ideal, 2.0), (noisy, 3.0)):
        sc = track.scenarios()[0]
        got = classical("lqr_fixed", track, sc, bset)
        want = LQRController.from_env(EnvConfig(**track.env_kwargs(sc)), flow_speed=factor * track.flutter_speed)
        np.testing.assert_array_equal(got.K, want.K)
    small = load_benchmark(path, "t", controllers=["open_loop"], episodes=2)
    run_benchmark(small, tmp_path / "out")
    path.write_text(path.read_text().replace("lqr_design_factor: 3.0", "lqr_design_factor: 2.5"))
    with pytest.raises(ValueError, match="holds results of another benchmark set"):
        run_benchmark(load_benchmark(path, "t", controllers=["open_loop"], episodes=2), tmp_path / "out", resume=True)


def test_store_commits_cells_and_metadata(tmp_path: Path) -> None:
    store = ResultsStore(tmp_path)
    store.put(("a", "s", "lqr", 0), {"x": 1.0, "y": float("inf"), "z": [float("nan")]})
    store.put(("a", "s", "lqr", 0), {"x": 2.0, "y": float("inf"), "z": []})  # replaces
    store.set_meta("set", {"name": "t"})
    again = ResultsStore(tmp_path)
    assert again.keys() == {("a", "s", "lqr", 0)} and len(again) == 1
    assert next(again.rows()) == {"x": 2.0, "y": float("inf"), "z": []}
    assert again.meta("set") == {"name": "t"} and again.meta("nope", 3) == 3


def _cells(out: Path) -> dict:
    data = json.loads((out / "results.json").read_text())
    return {
        (c["track"], c["scenario"], c["controller"], c["seed"]): {k: v for k, v in c.items() if k != "seconds"}
        for c in data["cells"]
    }


def _bench(args: list[str], cwd: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "agents", "benchmark", *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )


@pytest.mark.slow
def test_benchmark_end_to_end_and_resume_after_sigint_and_sigkill(tmp_path: Path) -> None:
    config = tmp_path / "tiny.yml"
    config.write_text(TINY)
    base = ["--config", str(config), "--set", "t"]
    ref = tmp_path / "ref"
    proc = _bench([*base, "--out", str(ref)], tmp_path)
    out, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err
    assert "## Track `ideal`" in out and "LQR (at each speed)" in out
    expected = _cells(ref)
    assert len(expected) == 3 * 3  # 2 + 1 scenarios, 3 controllers
    summary = json.loads((ref / "results.json").read_text())
    assert summary["tracks"]["ideal"]["reference"] == "lqr"  # the exact LQR is the best classical controller
    board = {e["controller"]: e for e in summary["tracks"]["ideal"]["leaderboard"]}
    assert board["lqr"]["total_cost_ratio"] == pytest.approx(1.0) and board["open_loop"]["stabilized"] == 0.0
    for name in ("results.md", "results.csv", "stabilized_ideal.png", "stabilized_noisy.png"):
        assert (ref / name).stat().st_size > 100, name
    # a second run of the same set into the same folder needs --resume, and then has nothing to do
    again = _bench([*base, "--out", str(ref)], tmp_path)
    _, err = again.communicate(timeout=300)
    assert again.returncode == 2 and "--resume" in err
    again = _bench([*base, "--out", str(ref), "--resume"], tmp_path)
    out, err = again.communicate(timeout=300)
    assert again.returncode == 0 and "9 cells in the store, 0 to run" in out, err
    for sig in (signal.SIGINT, signal.SIGKILL):
        run = tmp_path / f"killed-{sig.name}"
        proc = _bench([*base, "--out", str(run)], tmp_path)
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:  # wait until some, not all, cells are committed
            db = run / ResultsStore.FILE
            if db.exists():
                with sqlite3.connect(db, timeout=30) as con:
                    try:
                        n = con.execute("SELECT COUNT(*) FROM cells").fetchone()[0]
                    except sqlite3.OperationalError:
                        n = 0
                if n >= 2:
                    break
            time.sleep(0.05)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        kept, kept_seconds = len(ResultsStore(run)), ResultsStore(run).meta("seconds", 0.0)
        assert 2 <= kept < 9, (sig, kept)
        assert kept_seconds > 0, sig  # a stopped sitting's run time counts
        resume = [*base, "--out", str(run), "--resume"]
        if sig == signal.SIGINT:  # the hint is the exact command that resumes
            assert proc.returncode == 130 and "continue with flutter-env benchmark --config" in err
            resume = shlex.split(err.split("continue with ")[1].strip())[2:]
        resumed = _bench(resume, tmp_path)
        out, err = resumed.communicate(timeout=900)
        assert resumed.returncode == 0, err
        assert f"{kept} cells in the store, {9 - kept} to run" in out
        assert ResultsStore(run).meta("seconds") > kept_seconds  # the sittings' times add up
        assert _cells(run) == expected, sig
    # the reports are rebuilt from the store alone
    (ref / "results.md").unlink()
    write_reports(ref)
    assert (ref / "results.md").exists() and build_summary(ResultsStore(ref))["tracks"]["noisy"]["reference"]


def test_the_free_motion_of_a_drawn_wing_is_that_wings() -> None:
    """The undisturbed continuation that tells stabilized from not runs on each episode's own wing: with the
    wing drawn per episode, the open loop's continuation grows exactly where that episode's wing is unstable."""
    from flutter_env.analysis import flutter_speed
    from flutter_env.model import state_matrix
    from flutter_env.params import get_preset

    u = flutter_speed(get_preset("fig2"))  # (the default wing's flutter speed: about half the drawn wings unstable)
    kw = {"flow_speed": u, "uncertainty": {"k1": 0.3, "g1": 0.3, "chi": 0.15, "c1": 0.7}, "max_episode_steps": 400}
    batch = rollout(OpenLoop(4), episodes=40, seed=7, env_kwargs=kw)
    assert batch.params is not None and len({p.k1 for p in batch.params}) == 40
    growth = np.array([np.linalg.eigvals(state_matrix(p, u)).real.max() for p in batch.params])
    # (near-neutral wings, |growth| 20 time units < 0.02: neither verdict is certain within the continuation)
    checked = (np.abs(growth) > 1e-3) & ~batch.terminated
    assert (growth[checked] > 0).sum() >= 5 and (growth[checked] < 0).sum() >= 5
    np.testing.assert_array_equal(batch.free_growth[checked] > 1.0, growth[checked] > 0)


def test_envelope_decay_of_a_decaying_oscillation() -> None:
    from agents.evaluation import envelope_decay

    t = np.arange(1000) * 0.1
    norms = np.stack([np.exp(-0.02 * t) * (1.5 + np.cos(1.3 * t)), np.exp(0.01 * t) * (1.5 + np.sin(0.9 * t))], 1)
    rates = envelope_decay(norms, 0.1)
    assert rates[0] == pytest.approx(0.02, rel=0.05) and rates[1] == pytest.approx(-0.01, rel=0.1)
    assert np.isnan(envelope_decay(np.zeros((100, 1)), 0.1)).all()


@pytest.mark.slow
def test_a_provably_stable_slow_loop_is_stabilized_and_a_slowly_growing_one_is_not() -> None:
    """Issue 29: "stabilized" separates slow from unstable. Below the flutter speed (u_f = 0.1518) the open
    loop is stable, |z| = 0.99938 a step (a decay of 0.006 per unit time), too slow to reach a tenth of its
    start within the episode and its continuation; just above it grows at 0.001 per unit time."""
    from agents.evaluation import stabilized_episodes
    from flutter_env.plant.kernel import Kernel

    for u, stable in ((0.1, True), (0.16, False)):
        rho = np.abs(np.linalg.eigvals(Kernel(EnvConfig(flow_speed=u)).linear_model(u).discrete.Ad)).max()
        assert (rho < 1.0) == stable and abs(np.log(rho)) < 0.01  # the proof, and how slow
        batch = rollout(OpenLoop(4), episodes=4, seed=0, env_kwargs={"flow_speed": u})
        norms = np.linalg.norm(batch.states, axis=2)
        if stable:  # at least one episode is still above a tenth of its start at both ends: slow, not unstable
            assert ((norms[-1] > 0.1 * norms[0]) & (batch.free_peak > 0.1 * norms[0])).any()
            assert stabilized_episodes(batch).all() and (batch.free_decay > 1e-3).all()
        else:
            assert not stabilized_episodes(batch).any()
        metrics = episode_metrics(batch)
        assert metrics["stabilized_rate"] == float(stable) and np.isfinite(metrics["free_decay_rate"])


SPLIT = """
tracks:
  ideal: {env: {}}
  wings: {env: {uncertainty: {k1: 0.1}}, test_split: {spread_scale: 3.0}}
sets:
  s:
    tracks: [ideal, wings]
    controllers: [open_loop, lqr_fixed, lqr]
    episodes: 2
    grid: {speed_factors: [2.5], max_torques: [0.2], init_scales: [0.05]}
    test_split: {speed_factors: [5.0]}
"""


def test_test_split_cells_are_scored_beside_the_training_split(tmp_path: Path) -> None:
    from agents.benchmark import run_benchmark
    from agents.benchmark.controllers import classical

    config = tmp_path / "split.yml"
    config.write_text(SPLIT)
    bset = load_benchmark(config, "s")
    ideal, wings = bset.tracks
    (test,) = ideal.test_scenarios()
    assert test.test and test.factor == 5.0 and len(wings.test_scenarios()) == 1  # the grid's speed, wider wings
    assert wings.env_kwargs(wings.test_scenarios()[0])["uncertainty"] == {"k1": pytest.approx(0.3)}
    # a test-split design is made at the nearest training speed; the fixed gain stays at its own
    assert classical("lqr", ideal, test, bset).design_speed == pytest.approx(2.5 * ideal.flutter_speed)
    assert classical("lqr_fixed", ideal, test, bset).design_speed == pytest.approx(2.0 * ideal.flutter_speed)
    store = run_benchmark(bset, tmp_path / "out", log=lambda _: None)
    summary = build_summary(store)
    assert summary["status"]["complete"] and len(store) == 3 * (1 + 1) * 2
    for name in ("ideal", "wings"):
        t = summary["tracks"][name]
        assert t["reference"] == "lqr"  # chosen on the training split
        board = {e["controller"]: e for e in t["leaderboard"]}
        assert board["lqr"]["cells"] == board["lqr"]["test_split"]["cells"] == 1
        assert board["open_loop"]["test_split"]["stabilized"] == 0.0
        assert board["lqr"]["test_split"]["total_cost_ratio"] == pytest.approx(1.0)
        assert board["lqr_fixed"]["test_split"]["total_cost_ratio"] != pytest.approx(1.0)
    md = (tmp_path / "out" / "results.md").read_text()
    assert "test split: stabilized | test split: total cost ratio" in md
    assert "test split: u = 5 u_f" in md and "the wing spreads times 3" in md
    assert "| open loop | 0.0% | > T |" in md and "∞" not in md  # a settle time never reached: "> T"
    rows = (tmp_path / "out" / "results.csv").read_text().splitlines()
    assert sum(",test," in r for r in rows) == 3 * 2
