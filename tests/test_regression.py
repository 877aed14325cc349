"""Behaviour pinned as stored trajectories, compared at stated tolerances, with a report of where they differ.

``tests/data/regression.npz`` holds seeded runs of the code it was generated from (its ``__meta__``
entry names the commit), through public interfaces only:

- ``single/*``: the single env (``gymnasium.make``) on every configuration of
  ``tests/test_vector_env.py`` and on each option of the plant alone (nonlinear dynamics, sensors
  with noise, actuator lag, rate limit and delay, faults, Dryden and 1-cosine gusts, drawn wings,
  an observed speed with an air-data bias), 120 steps of stored random actions with its own resets
  after terminations and 40-step truncations, a reset with ``state``, ``flow_speed`` and
  ``params`` options and a reseed; and the default env over 300 steps;
- ``vector/*``: the native vector env (``gymnasium.make_vec(..., vectorization_mode=
  "vector_entry_point")``), 3 sub-envs, on the same configurations (next-step autoresets, partial
  resets with per-sub-env options, a reseed), and 2 sub-envs on the 48 quick-set scenarios that the
  former digests pinned;
- ``loop/*``: short closed loops (3 episodes of 200 steps) of LQR on the ideal track, LQG and
  H-infinity on the sensors and realistic tracks, built as the benchmark builds them
  (:func:`agents.benchmark.controllers.classical`) and run by :func:`agents.evaluation.rollout`;
- ``benchmark/*`` (``slow``): the benchmark's classical rows of its ``quick`` and ``classical``
  sets, each episode's cost, length, termination and free-motion growth, and the rows' metrics.

Each case is re-run with the stored actions, and every recorded quantity (the observation, reward,
flags and every numeric ``info`` entry, the wing of ``info["params"]`` by its fields) is compared
with the stored one:

========================================  =====================================================
quantity                                  tolerance (``|new - stored| <= allowed``)
========================================  =====================================================
observation (float32)                     one float32 ulp of the stored value + 1e-12: it is
                                          the float64 observation rounded to float32, whose
                                          last bit a change of 1e-16 in float64 can flip
reward, info floats (state, sensors,      ``1e-10 |stored| + 1e-12``: the values here are at
torque, torque_command, gust, costs,      most ~1e2 (a state cost at failure), mostly 1e-3 to
flow speeds, params, fault time)          1; reordered sums move them by a few 1e-16
                                          relative, which the runs amplify by 50-230 (a 1e-13
                                          relative change of the initial state, 120 steps,
                                          measured on default, sampled_fragile, realistic and
                                          both nonlinear configurations): 1e-10 keeps four
                                          orders of margin and still catches any real change
terminated, truncated, info masks         exact: a flag that changes is a different episode
(``_state``, ...), fault ``active``
closed loops: per-episode cost, steps,    ``1e-9 |stored| + 1e-15`` (states ``+ 1e-12``): the
states, the benchmark's metrics           issue's "the benchmark's classical rows the same to
                                          1e-9"; the episode lengths exact
free-motion growth and peak               ``1e-6 |stored| + 1e-15``: another episode length of
                                          motion from the episode's end state (the code of
                                          736ff88 moves them by up to 9.5e-7 with two BLAS
                                          threads instead of one)
free-motion growth ratio where the free   not compared: a ratio of norms at the float32 floor of
motion's peak is below 1e-9 (FREE_FLOOR)  the policy's torques (1e-45 here) is rounding
the rows' fitted decay rates              ``decay_rate`` 1e-5 relative, ``free_decay_rate``
                                          1e-6 relative + 5e-3 (it counts above 1e-3 only):
                                          both are fitted through motion down to that floor
========================================  =====================================================

A failure prints, per case, the configuration, then for every quantity that differs: the first
place (event: ``reset`` or ``step k`` of the run, the sub-environment, the component), the
stored and the new value, the largest deviation and how many values are out of tolerance. A
trajectory that terminates (or truncates) at another step than the stored one is a real
difference of behaviour, reported first as such ("stored terminates at step 57, new at 58").

``python scripts/regression_fixture.py --check`` runs every case (the slow ones too) and prints
every difference at once, without writing anything.

Regenerating (``python scripts/regression_fixture.py``) is legitimate only for a deliberate
change of behaviour (of the dynamics, the reward, the random streams, the configurations here),
made in its own commit with a line in CHANGELOG.md that says what changed and why (and a new
env version if the dynamics or reward changed). It must never be used to make a refactor pass:
a refactor that moves a value out of these tolerances has changed behaviour, and the report
says where.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import flutter_env  # noqa: F401  (registers the id)

FIXTURE = Path(__file__).resolve().parent / "data" / "regression.npz"

RTOL, ATOL = 1e-10, 1e-12  # open-loop trajectories (the table of the module docstring)
LOOP_RTOL, LOOP_ATOL, LOOP_STATE_ATOL = 1e-9, 1e-15, 1e-12  # closed loops and the benchmark's rows

DRYDEN = {"type": "dryden", "intensity": 0.02, "scale": 5.0}


@dataclass(frozen=True)
class Case:
    """A seeded run of random actions: ``resets`` are ``(step, options)`` of extra ``reset`` calls before that
    step (besides the autoresets); the option ``"params": "first"`` passes the first episode's ``info["params"]``
    back. ``num_envs`` None: the single env with its own resets after termination or truncation."""

    kwargs: dict[str, Any]
    num_envs: int | None = None
    steps: int = 150
    seed: int = 5
    max_episode_steps: int | None = 50
    resets: tuple[tuple[int, dict[str, Any]], ...] = ()
    action_range: float = 1.2


def _speed_option(kw: dict[str, Any]) -> float | None:
    """A flow speed for a reset option: inside a sampled range; none for a fixed speed that is observed."""
    u = kw.get("flow_speed")
    if isinstance(u, (tuple, list)):
        return 0.5 * (u[0] + u[1])
    return None if kw.get("observe_flow_speed") else 0.35


def _single_resets(kw: dict[str, Any]) -> tuple[tuple[int, dict[str, Any]], ...]:
    opts: dict[str, Any] = {"state": [0.02, -0.01, 0.015, -0.02, 0.0, 0.01, 0.0, -0.01]}
    if (u := _speed_option(kw)) is not None:
        opts["flow_speed"] = u
    if kw.get("uncertainty"):
        opts["params"] = "first"
    return ((60, opts), (110, {"seed": 9}))


def _vector_resets(kw: dict[str, Any], n: int) -> tuple[tuple[int, dict[str, Any]], ...]:
    x0 = (0.01 * np.arange(1, n + 1)[:, None] * np.array([1.0, -1.0, 0.5, -0.5, 0.0, 0.2, 0.0, -0.2])).tolist()
    first: dict[str, Any] = {"reset_mask": [False] + [True] * (n - 1), "state": x0}
    second: dict[str, Any] = {"reset_mask": [True] + [False] * (n - 1)}
    if (u := _speed_option(kw)) is not None:
        second["flow_speed"] = [u] * n
    if kw.get("uncertainty"):
        second["params"] = "first"
    return ((50, first), (70, second), (85, {"seed": 7}))


# the configurations of tests/test_vector_env.py (without its two episode lengths: max_episode_steps sets them)
VECTOR_CONFIGS: dict[str, dict[str, Any]] = {
    "default": {},
    "sampled_fragile": {"flow_speed": (0.2, 1.5), "angle_limit": 0.3},
    "noise_dryden": {"obs_noise": 0.01, "gust": DRYDEN, "init_scale": 0.2, "angle_limit": 0.5},
    "cosine_short": {
        "gust": {"type": "1-cosine", "amplitude": (-0.1, 0.1), "start": (0.0, 2.0), "length": 1.0},
        "init_scale": (0.01, 0.3),
        "flow_speed": (0.2, 0.4),
    },
    "subset_weights": {
        "actuated": ("phi1", "theta1"),
        "Q": np.diag(np.arange(1.0, 9.0)).tolist(),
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
}

# single-env configurations: each option of the plant on its own, then together
SINGLE_CONFIGS: dict[str, dict[str, Any]] = {
    **VECTOR_CONFIGS,
    "nonlinear_plain": {"dynamics": "nonlinear", "init_scale": 0.2, "flow_speed": 0.5},
    "sensors_noise": {"observation": "sensors", "obs_noise": 0.01, "flow_speed": (0.2, 0.6)},
    "actuator_lag_rate_delay": {
        "actuator": {"bandwidth": 8.0, "rate_limit": 0.5, "delay": 2},
        "observe_actuator": True,
        "init_scale": 0.1,
    },
    "faults_loss_sensors": {
        "observation": "sensors",
        "faults": {"actuator": "theta2", "kind": "loss", "effectiveness": 0.5, "at": [1.0, 2.0]},
    },
    "dryden_sampled": {"gust": DRYDEN, "flow_speed": (0.2, 0.6), "observe_flow_speed": True},
    "cosine_fixed": {"gust": {"type": "1-cosine", "amplitude": 0.05, "start": 1.0, "length": 3.0}, "init_scale": 0.01},
    "observed_speed_bias": {
        "observe_flow_speed": True,
        "flow_speed": (0.2, 0.6),
        "flow_speed_bias": 0.05,
        "uncertainty": {"k1": 0.2, "g1": 0.2, "chi": 0.1, "c1": 0.5},
        "obs_noise": 0.01,
    },
    "realistic_track": {
        "params": "fig2",
        "observation": "sensors",
        "obs_noise": 0.01,
        "actuator": {"bandwidth": 20.0, "rate_limit": 2.0, "delay": 1},
        "uncertainty": {"k1": 0.2, "g1": 0.2, "chi": 0.1, "c1": 0.5},
        "gust": {"type": "dryden", "intensity": 0.01, "scale": 5.0},
        "flow_speed": (0.2, 0.6),
        "observe_flow_speed": True,
        "flow_speed_bias": 0.02,
        "max_torque": 0.2,
    },
}

# the benchmark's quick-set scenarios of the former digests: u_f * (1.5, 2, 4, 6) for fig2
QUICK_SPEEDS = (0.22762693562017383, 0.30350258082689846, 0.6070051616537969, 0.9105077424806953)
QUICK_CONFIGS: dict[str, dict[str, Any]] = {
    f"quick_u{k}_m{m}_s{s}_{'dryden' if g else 'calm'}": {
        "params": "fig2",
        "flow_speed": u,
        "observe_flow_speed": True,
        "max_torque": m,
        "init_scale": s,
        **({"gust": {"type": "dryden", "intensity": 0.01, "scale": 5.0}} if g else {}),
    }
    for (k, u), m, s, g in itertools.product(enumerate(QUICK_SPEEDS), (10.0, 0.2, 0.05), (0.05, 0.2), (False, True))
}


def _cases() -> dict[str, Case]:
    cases: dict[str, Case] = {}
    for name, kw in SINGLE_CONFIGS.items():
        cases[f"single/{name}"] = Case(kw, steps=120, max_episode_steps=40, resets=_single_resets(kw))
    cases["single/default_long"] = Case({}, steps=300, max_episode_steps=None)
    cases["single/cosine_episode_length"] = Case(
        {**VECTOR_CONFIGS["cosine_short"], "episode_length": 8.0}, steps=120, max_episode_steps=80
    )
    for name, kw in VECTOR_CONFIGS.items():
        cases[f"vector/{name}"] = Case(kw, num_envs=3, steps=100, max_episode_steps=40, resets=_vector_resets(kw, 3))
    for name, kw in QUICK_CONFIGS.items():
        cases[f"vector/{name}"] = Case(kw, num_envs=2, steps=16, max_episode_steps=None)
    return cases


CASES = _cases()


# ------------------------------------------------------------------------------------------------
# recording: every call's results as flat float arrays, one row per call, one column block per sub-env
def _numbers(value: Any) -> list[float] | None:
    """The numbers of one info entry of one (sub-)env: a float, an array, a dataclass (the wing), or None."""
    if value is None:
        return None
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return [
            float(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if isinstance(getattr(value, f.name), (int, float)) and not isinstance(getattr(value, f.name), str)
        ]
    return np.asarray(value, dtype=np.float64).reshape(-1).tolist()


def _leaves(prefix: str, value: Any, n: int | None) -> Iterator[tuple[str, list[list[float] | None]]]:
    """``(name, per-sub-env numbers)`` of an info entry (``n`` None: the single env, one "sub-env")."""
    if isinstance(value, dict):
        for key in value:
            yield from _leaves(f"{prefix}[{key}]", value[key], n)
        return
    if n is None:
        items = [value]
    else:  # one entry per sub-env: the rows of a batched array, or the objects (wings, labels) of an object array
        a = np.asarray(value)
        items = list(a) if a.dtype == object else list(a.reshape(n, -1))
    if any(isinstance(v, str) or getattr(v, "dtype", np.dtype(float)).kind in "US" for v in items):
        return  # (labels: the fault's actuator and kind, echoing the configuration)
    yield prefix, [_numbers(v) for v in items]


@dataclass
class Recording:
    """The calls of a run: ``events`` (``reset(...)`` / ``step k``) and per field the rows of numbers."""

    n: int
    n_single: bool = False
    events: list[str] = field(default_factory=list)
    rows: list[dict[str, list[list[float] | None]]] = field(default_factory=list)

    def add(
        self,
        event: str,
        obs: Any,
        info: dict[str, Any],
        reward: Any = None,
        terminated: Any = None,
        truncated: Any = None,
    ) -> None:
        single = self.n_single
        row: dict[str, list[list[float] | None]] = {"observation": _split(obs, self.n, single)}
        for name, value in (("reward", reward), ("terminated", terminated), ("truncated", truncated)):
            if value is not None:
                row[name] = _split(value, self.n, single)
        for key in info:
            for name, numbers in _leaves(f"info[{key}]", info[key], None if single else self.n):
                row[name] = numbers
        self.events.append(event)
        self.rows.append(row)

    def arrays(self) -> dict[str, np.ndarray]:
        """Per field an array (rows, sub-envs, width), NaN where a row lacks it; the observation float32."""
        names: list[str] = []
        for row in self.rows:
            names += [k for k in row if k not in names]
        out = {}
        for name in names:
            width = max((len(v) for row in self.rows for v in row.get(name, []) if v is not None), default=0)
            a = np.full((len(self.rows), self.n, width), np.nan)
            for r, row in enumerate(self.rows):
                for i, v in enumerate(row.get(name, [])):
                    if v is not None:
                        a[r, i, : len(v)] = v
            out[name] = a.astype(np.float32) if name == "observation" else a
        return out


def _split(value: Any, n: int, single: bool) -> list[list[float] | None]:
    a = np.asarray(value, dtype=np.float64)
    return [a.reshape(-1).tolist()] if single else [list(r) for r in a.reshape(n, -1)]


def _options(opts: dict[str, Any], first_params: Any, n: int | None) -> tuple[int | None, dict[str, Any]]:
    opts = dict(opts)
    seed = opts.pop("seed", None)
    if opts.get("params") == "first":
        opts["params"] = first_params if n is None else list(first_params)
    for key in ("state", "reset_mask"):
        if key in opts:
            opts[key] = np.asarray(opts[key], dtype=bool if key == "reset_mask" else np.float64)
    return seed, opts


def run_case(case: Case, actions: np.ndarray) -> tuple[dict[str, np.ndarray], list[str]]:
    """Run ``case`` with ``actions`` (steps, [num_envs,] n_act): every call's results, and the calls."""
    kw = dict(case.kwargs)
    if case.max_episode_steps is not None:
        kw["max_episode_steps"] = case.max_episode_steps
    n = case.num_envs
    rec = Recording(n=n or 1, n_single=n is None)
    if n is None:
        env = gym.make("TwoPlateWing-v0", **kw)
    else:
        env = gym.make_vec("TwoPlateWing-v0", num_envs=n, vectorization_mode="vector_entry_point", **kw)
    resets = dict(case.resets)
    obs, info = env.reset(seed=case.seed)
    first_params = info.get("params")
    rec.add(f"reset(seed={case.seed})", obs, info)
    done = False
    for k in range(case.steps):
        if k in resets:
            seed, opts = _options(resets[k], first_params, n)
            obs, info = env.reset(seed=seed, options=opts or None)
            rec.add(f"reset(seed={seed}, options={sorted(opts)}) before step {k}", obs, info)
            done = False
        elif done:  # the single env's own reset after termination or truncation
            obs, info = env.reset()
            rec.add(f"reset() before step {k}", obs, info)
        obs, reward, terminated, truncated, info = env.step(actions[k])
        rec.add(f"step {k}", obs, info, reward, terminated, truncated)
        done = n is None and bool(terminated or truncated)
    env.close()
    out = rec.arrays()
    out["actions"] = np.asarray(actions)
    return out, rec.events


def case_actions(case: Case) -> np.ndarray:
    """The case's random actions (stored with it: the test replays the stored ones)."""
    probe = gym.make("TwoPlateWing-v0", **case.kwargs)
    n_act = probe.action_space.shape[0]
    probe.close()
    shape = (case.steps, n_act) if case.num_envs is None else (case.steps, case.num_envs, n_act)
    r = case.action_range
    return np.random.default_rng(case.seed).uniform(-r, r, shape).astype(np.float32)


# ------------------------------------------------------------------------------------------------
# closed loops: short episodes with their states, and the benchmark's classical rows themselves
CLOSED_LOOP_EPISODES, CLOSED_LOOP_STEPS = 3, 200
CLOSED_LOOPS = {  # (quick-set track, speed factor, controller)
    "loop/ideal_lqr": ("ideal", 3.0, "lqr"),
    "loop/ideal_lqr_fixed": ("ideal", 4.0, "lqr_fixed"),
    "loop/sensors_lqg": ("sensors", 3.0, "lqg"),
    "loop/sensors_hinf": ("sensors", 3.0, "hinf"),
    "loop/realistic_lqg": ("realistic", 3.0, "lqg"),
    "loop/realistic_hinf": ("realistic", 3.0, "hinf"),
}
#: The classical controllers of the benchmark's rows (MPC left out: OSQP stops at its own tolerance, ~1e-4,
#: so its rows move with any rounding; it is no plant behaviour to pin at 1e-9).
CLASSICAL = ("open_loop", "lqr_fixed", "lqr", "lqg", "hinf")
BENCHMARK_SETS = {
    "quick": ("ideal", "sensors", "realistic"),
    "classical": ("actuator", "uncertain", "gust", "coupled", "nonlinear"),
}


def _benchmark(set_name: str) -> Any:
    from agents.benchmark.config import load_benchmark

    return load_benchmark(None, set_name)


def _track(bset: Any, name: str) -> Any:
    return next(t for t in bset.tracks if t.name == name)


def _scenario(track: Any, factor: float) -> Any:
    return next(sc for sc in track.scenarios() if sc.factor == factor)


def run_closed_loop(name: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """A short closed-loop run (its env keywords, then the arrays): each episode's cost, length, states."""
    from agents.benchmark.controllers import classical
    from agents.evaluation import rollout

    track_name, factor, controller = CLOSED_LOOPS[name]
    bset = _benchmark("quick")
    track = _track(bset, track_name)
    sc = _scenario(track, factor)
    kw = track.env_kwargs(sc)
    batch = rollout(
        classical(controller, track, sc, bset),
        episodes=CLOSED_LOOP_EPISODES,
        seed=bset.seed,
        env_kwargs=kw,
        max_steps=CLOSED_LOOP_STEPS,
    )
    return kw, {
        "cost": batch.cost,
        "steps": batch.steps.astype(np.float64),
        "states": batch.states,
        "terminated": batch.terminated.astype(np.float64),
        "free_growth": batch.free_growth,
        "free_peak": batch.free_peak,
    }


def run_benchmark_track(set_name: str, track_name: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The benchmark's classical rows of one track: per scenario and controller, each episode's cost, length,
    termination and free-motion growth and peak, and the row's metrics (:func:`agents.evaluation.episode_metrics`)."""
    from agents.benchmark.controllers import NotApplicable, classical
    from agents.evaluation import episode_metrics, rollout

    bset = _benchmark(set_name)
    track = _track(bset, track_name)
    kwargs: dict[str, Any] = {}
    out: dict[str, np.ndarray] = {}
    for sc in track.scenarios():
        for controller in CLASSICAL:
            if controller not in bset.controllers:
                continue
            row = f"u{sc.factor:g}_m{sc.max_torque:g}_s{sc.init_scale:g}/{controller}"
            kwargs[row] = track.env_kwargs(sc)
            try:
                ctrl = classical(controller, track, sc, bset)
            except NotApplicable:
                continue
            batch = rollout(ctrl, episodes=bset.episodes, seed=bset.seed, env_kwargs=track.env_kwargs(sc))
            metrics = episode_metrics(batch)
            out[f"{row}/cost"] = batch.cost
            out[f"{row}/steps"] = batch.steps.astype(np.float64)
            out[f"{row}/terminated"] = batch.terminated.astype(np.float64)
            out[f"{row}/free_growth"] = batch.free_growth
            out[f"{row}/free_peak"] = batch.free_peak
            out[f"{row}/metrics"] = np.array([float(metrics[k]) for k in sorted(metrics)])
            kwargs[f"{row}/metrics"] = sorted(metrics)
    return kwargs, out


# ------------------------------------------------------------------------------------------------
# comparison
def _exact(name: str) -> bool:
    last = name.rsplit("[", 1)[-1].rstrip("]")
    return (
        name in ("terminated", "truncated", "steps")
        or last.startswith("_")
        or last == "active"
        or name.endswith("/steps")
        or name.endswith("/terminated")
    )


def allowed(name: str, stored: np.ndarray, loop: bool = False) -> np.ndarray:
    """The largest deviation allowed for each stored value of quantity ``name`` (module docstring)."""
    a = np.abs(stored.astype(np.float64))
    if _exact(name):
        return np.zeros_like(a)
    if name == "observation":
        return np.spacing(np.abs(stored).astype(np.float32)).astype(np.float64) + ATOL
    if loop:
        if name.endswith(("free_growth", "free_peak")):
            return FREE_RTOL * a + LOOP_ATOL
        floor = LOOP_STATE_ATOL if name.endswith(("states", "torques")) else LOOP_ATOL
        return LOOP_RTOL * a + floor
    return RTOL * a + ATOL


def _where(events: list[str] | None, index: tuple[int, ...], shape: tuple[int, ...]) -> str:
    if events is not None and len(shape) == 3:  # (row, sub-env, component)
        r, i, j = index
        env = f", sub-env {i}" if shape[1] > 1 else ""
        return f"at {events[r]}{env}, component {j}"
    return f"at index {index}"


def _terminations(stored: dict[str, np.ndarray], new: dict[str, np.ndarray], events: list[str]) -> list[str]:
    lines = []
    for flag in ("terminated", "truncated"):
        if flag not in stored or flag not in new or stored[flag].shape != new[flag].shape:
            continue
        s, t = stored[flag][..., 0], new[flag][..., 0]
        for i in range(s.shape[1]):
            a = [events[r] for r in np.flatnonzero(s[:, i] == 1)]
            b = [events[r] for r in np.flatnonzero(t[:, i] == 1)]
            if a != b:
                env = f" of sub-env {i}" if s.shape[1] > 1 else ""
                k = next((k for k, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), min(len(a), len(b)))
                lines.append(
                    f"  {flag}{env}: stored at {a[k] if k < len(a) else 'no further step'}, new at "
                    f"{b[k] if k < len(b) else 'no further step'} (the episode ends at another step: "
                    f"a real change of behaviour)"
                )
    return lines


#: The free motion of a loop that has brought the wing to rest reaches the float32 floor of the
#: policy's torques (norms of 1e-45 and 1e-14 are stored here): a growth ratio of such norms, and a
#: decay rate fitted through them, is rounding, not behaviour (the code of 736ff88 gave ratios 25 %
#: apart with one and two BLAS threads). Below FREE_FLOOR of the second half's peak (absolute; the
#: initial norms are 1e-2 to 1e-1, and the benchmark counts growth only above 1e-3 of them) the growth
#: ratio is not compared; the rows' median decay rates get RATE_RTOL, and the fitted rate of the
#: continuation, which counts only above MIN_DECAY = 1e-3, RATE_ATOL.
#: Above the floor, the free motion starts from the episode's end state and runs another episode
#: length: its growth and peak get FREE_RTOL. Measured on the code of 736ff88 with two BLAS threads
#: against one (scripts/regression_fixture.py --check): costs up to 1.1e-7 apart, states 1.3e-7, free
#: peaks 9e-8, growth ratios 9.5e-7, the rows' decay rates 1.5e-7 (the loops amplify rounding).
FREE_FLOOR = 1e-9
FREE_RTOL = 1e-6
RATE_RTOL = {"decay_rate": 1e-5, "free_decay_rate": 1e-6}
RATE_ATOL = {"decay_rate": 0.0, "free_decay_rate": 5e-3}


def _floored(
    stored: dict[str, np.ndarray], new: dict[str, np.ndarray], config: Any
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """``stored`` and ``new`` with the quantities of motion at the float32 floor made comparable (FREE_FLOOR)."""
    stored, new = dict(stored), dict(new)
    for name in [k for k in stored if k.endswith("free_growth") and k in new]:
        peak = name[: -len("free_growth")] + "free_peak"
        if peak in stored and peak in new and stored[peak].shape == new[peak].shape == stored[name].shape:
            floor = np.maximum(np.abs(stored[peak]), np.abs(new[peak])) < FREE_FLOOR
            stored[name], new[name] = np.where(floor, 0.0, stored[name]), np.where(floor, 0.0, new[name])
    names = config if isinstance(config, dict) else {}
    for name in [k for k in stored if k.endswith("/metrics") and k in new]:
        keys = names.get(name)
        if (
            not isinstance(keys, (list, tuple))
            or len(keys) != stored[name].size
            or stored[name].shape != new[name].shape
        ):
            continue
        s, t = stored[name].astype(np.float64).copy(), new[name].astype(np.float64).copy()
        for i, key in enumerate(keys):
            if key in RATE_RTOL and abs(t[i] - s[i]) <= RATE_RTOL[key] * abs(s[i]) + RATE_ATOL[key]:
                t[i] = s[i]  # within the rate's own tolerance
        stored[name], new[name] = s, t
    return stored, new


def compare(
    case: str,
    stored: dict[str, np.ndarray],
    new: dict[str, np.ndarray],
    *,
    events: list[str] | None = None,
    new_events: list[str] | None = None,
    loop: bool = False,
    config: Any = None,
) -> list[str]:
    """Lines that say where ``new`` differs from ``stored`` beyond the tolerances (none: the same).

    ``events`` (and ``new_events``, the new run's): the calls of a run, one per row of its quantities.
    Runs whose calls part (a single env resetting after a termination at another step) are compared
    up to the first call where they part, and the parting is reported first."""
    lines: list[str] = []
    if events is not None and new_events is not None and new_events != events:
        r = next(
            (k for k, (a, b) in enumerate(zip(events, new_events, strict=False)) if a != b),
            min(len(events), len(new_events)),
        )
        lines.append(
            f"  the calls part at call {r}: stored {events[r] if r < len(events) else 'end'!r}, new "
            f"{new_events[r] if r < len(new_events) else 'end'!r} (an episode that ends at another step: "
            f"a real change of behaviour)"
        )
        stored = {k: (v[:r] if k != "actions" else v) for k, v in stored.items()}
        new = {k: (v[:r] if k != "actions" else v) for k, v in new.items()}
    if events is not None:
        lines += _terminations(stored, new, events)
    for name in sorted(set(stored) - set(new)):
        lines.append(f"  {name}: stored, but no longer recorded (an info key or field gone)")
    for name in sorted(set(new) - set(stored)):
        lines.append(f"  {name}: recorded now, not stored (a new info key or field)")
    if loop:
        stored, new = _floored(stored, new, config)
    for name in [k for k in stored if k in new]:
        s, t = stored[name], new[name]
        if s.shape != t.shape:
            lines.append(f"  {name}: stored shape {s.shape}, new {t.shape}")
            continue
        s64, t64 = s.astype(np.float64), t.astype(np.float64)
        same_nan = np.isnan(s64) == np.isnan(t64)
        with np.errstate(invalid="ignore"):  # (inf - inf: an equal infinite growth is no deviation)
            dev = np.where((np.isnan(s64) & np.isnan(t64)) | (s64 == t64), 0.0, np.abs(t64 - s64))
        bad = ~same_nan | (dev > np.nan_to_num(allowed(name, s, loop), nan=np.inf))
        if not bad.any():
            continue
        first = tuple(int(x) for x in np.argwhere(bad)[0])
        finite = np.where(same_nan, dev, 0.0)
        worst = tuple(int(x) for x in np.unravel_index(np.nanargmax(finite), finite.shape))
        rel = finite[worst] / max(abs(float(s64[worst])), 1e-300)
        lines.append(
            f"  {name}: {int(bad.sum())} of {bad.size} values out of tolerance; first "
            f"{_where(events, first, s.shape)}: stored {float(s64[first])!r}, new {float(t64[first])!r}; "
            f"max deviation {finite[worst]:.3e} ({rel:.3e} relative) "
            f"{_where(events, worst, s.shape)}"
        )
    if lines:
        lines.insert(0, f"{case} differs from the stored trajectory (configuration {config!r}):")
    return lines


# ------------------------------------------------------------------------------------------------
# the fixture file
def _json(value: Any) -> Any:
    return json.loads(json.dumps(value, default=lambda o: o.tolist() if isinstance(o, np.ndarray) else repr(o)))


def generate(include_slow: bool = True) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, Any]]:
    """Every case's quantities, and the metadata (per case its configuration and calls)."""
    cases: dict[str, dict[str, np.ndarray]] = {}
    meta: dict[str, Any] = {"cases": {}}
    for name, case in CASES.items():
        actions = case_actions(case)
        cases[name], events = run_case(case, actions)
        meta["cases"][name] = {"config": _json(dataclasses.asdict(case)), "events": events}
    for name in CLOSED_LOOPS:
        kw, cases[name] = run_closed_loop(name)
        meta["cases"][name] = {"config": _json(kw)}
    for set_name, tracks in BENCHMARK_SETS.items():
        if set_name != "quick" and not include_slow:
            continue
        for track in tracks:
            name = f"benchmark/{set_name}/{track}"
            kw, cases[name] = run_benchmark_track(set_name, track)
            meta["cases"][name] = {"config": _json(kw)}
    return cases, meta


def write(path: Path, cases: dict[str, dict[str, np.ndarray]], meta: dict[str, Any]) -> None:
    """One compressed float64 array per case (its quantities flattened one after the other: an array per
    quantity would cost more in zip headers than in numbers), their names, shapes and dtypes in ``__meta__``."""
    arrays = {}
    for name, quantities in cases.items():
        meta["cases"][name]["fields"] = [[q, list(v.shape), str(v.dtype)] for q, v in quantities.items()]
        arrays[name] = np.concatenate([np.asarray(v, dtype=np.float64).reshape(-1) for v in quantities.values()])
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, __meta__=np.array(json.dumps(meta)), **arrays)


def read(path: Path) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, Any]]:
    """What :func:`write` wrote: per case its quantities, and the metadata."""
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["__meta__"]))
        cases: dict[str, dict[str, np.ndarray]] = {}
        for name in data.files:
            if name == "__meta__":
                continue
            flat, at, cases[name] = data[name], 0, {}
            for quantity, shape, dtype in meta["cases"][name]["fields"]:
                size = int(np.prod(shape))
                cases[name][quantity] = flat[at : at + size].reshape(shape).astype(dtype)
                at += size
    return cases, meta


@functools.lru_cache(maxsize=1)
def stored() -> tuple[dict[str, dict[str, np.ndarray]], dict[str, Any]]:
    """The fixture: per case its quantities, and the metadata."""
    if not FIXTURE.is_file():
        pytest.fail(f"the regression fixture {FIXTURE} is missing (python scripts/regression_fixture.py makes it)")
    return read(FIXTURE)


def _check(
    name: str, new: dict[str, np.ndarray], config: Any, *, loop: bool, new_events: list[str] | None = None
) -> None:
    cases, meta = stored()
    if name not in cases:
        pytest.fail(f"{name} is not in the fixture {FIXTURE}: regenerate it (module docstring)")
    entry = meta["cases"][name]
    if entry["config"] != _json(config):
        pytest.fail(
            f"{name}: the configuration is not the stored one (stored {entry['config']!r}, now "
            f"{_json(config)!r}): a changed case needs a regenerated fixture (module docstring)"
        )
    lines = compare(name, cases[name], new, events=entry.get("events"), new_events=new_events, loop=loop, config=config)
    if lines:
        pytest.fail(
            "\n".join(lines[:40] + ([f"  ... {len(lines) - 40} more"] if len(lines) > 40 else [])), pytrace=False
        )


# ------------------------------------------------------------------------------------------------
# the tests
def test_the_fixture_holds_every_case() -> None:
    cases, meta = stored()
    want = set(CASES) | set(CLOSED_LOOPS) | {f"benchmark/{s}/{t}" for s, ts in BENCHMARK_SETS.items() for t in ts}
    assert set(meta["cases"]) == want
    assert set(cases) <= want
    assert FIXTURE.stat().st_size < 2_500_000


@pytest.mark.parametrize("name", sorted(CASES))
def test_trajectory_is_the_stored_one(name: str) -> None:
    case = CASES[name]
    cases, _ = stored()
    if name not in cases:
        pytest.fail(f"{name} is not in the fixture {FIXTURE}: regenerate it (module docstring)")
    new, events = run_case(case, cases[name]["actions"])
    _check(name, new, dataclasses.asdict(case), loop=False, new_events=events)


@pytest.mark.parametrize("name", sorted(CLOSED_LOOPS))
def test_closed_loop_is_the_stored_one(name: str) -> None:
    kw, new = run_closed_loop(name)
    _check(name, new, kw, loop=True)


@pytest.mark.slow  # (50 episodes of 1000 steps per row: 3-10 s a track)
@pytest.mark.filterwarnings("ignore:flow_speed .* is above the divergence speed:UserWarning")  # (the coupled track)
@pytest.mark.parametrize(("set_name", "track"), [(s, t) for s, ts in BENCHMARK_SETS.items() for t in ts])
def test_benchmark_classical_rows_are_the_stored_ones(set_name: str, track: str) -> None:
    kw, new = run_benchmark_track(set_name, track)
    _check(f"benchmark/{set_name}/{track}", new, kw, loop=True)
