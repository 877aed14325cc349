"""Hostile inputs, generated: every rejection names its argument, single and vector env agree, the CLI never
shows a traceback.

Hypothesis with a fixed seed (``derandomize``) and bounded examples, so the run is the same every time.
"""

from __future__ import annotations

import contextlib
import io
import math
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from agents.cli import main  # noqa: E402
from flutter_env.env import TwoPlateWingEnv  # noqa: E402
from flutter_env.plant.config import EnvConfig, keywords  # noqa: E402
from flutter_env.vector_env import TwoPlateWingVectorEnv  # noqa: E402

FUZZ = settings(
    max_examples=60,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(-10, 10),
    st.sampled_from([0, 0.0, -0.0, 1e-300, 1e300, 0.05, 0.3, 2.5, 1e6]),
)
values = st.one_of(
    numbers,
    st.none(),
    st.booleans(),
    st.text(max_size=4),
    st.lists(numbers, max_size=5),
    st.dictionaries(st.text(max_size=3), numbers, max_size=2),
)
#: For keywords also numbers as strings and booleans, alone and inside lists.
keyword_values = st.one_of(
    values,
    st.sampled_from(["0.1", "1", "nan", b"0.2", True, False]),
    st.lists(st.one_of(numbers, st.booleans(), st.sampled_from(["0.1", "2"])), max_size=4),
)
_HAND = {
    "params": st.one_of(st.sampled_from(["fig2", "fig3", "fig9", ""]), values),
    "aero": st.one_of(st.sampled_from(["paper", "quasi-steady", "unsteady", "potential"]), values),
    "unsteady": st.one_of(st.fixed_dictionaries({}, optional={"b1": numbers, "A2": numbers}), values),
    "flow_speed": st.one_of(numbers, st.tuples(numbers, numbers), values),
    "observe_flow_speed": st.one_of(st.booleans(), values),
    "dt": st.one_of(st.sampled_from([0.05, 0.1, 0.2, 0.0, -1.0, 1e-9, 20.0]), values),
    "actuated": st.one_of(st.lists(st.sampled_from(["phi1", "phi2", "theta1", "theta2", "phi3"]), max_size=4), values),
    "max_torque": st.one_of(numbers, st.lists(numbers, max_size=4), values),
    "init_scale": st.one_of(numbers, st.tuples(numbers, numbers), values),
    "angle_limit": st.one_of(numbers, values),
    "observation": st.one_of(st.sampled_from(["state", "angles", "sensors", "pixels"]), values),
    "obs_noise": st.one_of(st.sampled_from([0.0, 0.01, -0.1]), st.lists(numbers, max_size=8), values),
    "observe_actuator": st.one_of(st.booleans(), values),
    "actuator": st.one_of(
        st.fixed_dictionaries({}, optional={"bandwidth": numbers, "rate_limit": numbers, "delay": st.integers(-2, 60)}),
        values,
    ),
    "gust": st.one_of(
        st.sampled_from(
            [
                None,
                {"type": "dryden"},
                {"type": "dryden", "scale": 1e-9},
                {"type": "1-cosine", "amplitude": 0.05},
                {"type": "sine"},
            ]
        ),
        values,
    ),
    "uncertainty": st.one_of(
        st.dictionaries(st.sampled_from(["k1", "g1", "xi", "c1", "k9"]), numbers, max_size=2), values
    ),
    "faults": st.one_of(
        st.fixed_dictionaries(
            {"actuator": st.sampled_from(["phi1", "theta2", "phi3"])},
            optional={
                "kind": st.sampled_from(["stuck", "loss", "x"]),
                "effectiveness": numbers,
                "at": st.tuples(numbers, numbers),
            },
        ),
        values,
    ),
}
#: Every keyword of the declaration is fuzzed: the hand-made strategies above, generic hostile values elsewhere.
KEYWORDS = {name: st.one_of(_HAND[name], keyword_values) if name in _HAND else keyword_values for name in keywords()}


def _named(exc: BaseException, kwargs: dict) -> bool:
    text = str(exc)
    return any(key in text for key in kwargs) or "keyword" in text


@FUZZ
@given(st.fixed_dictionaries({}, optional=KEYWORDS), st.integers(0, 2**31 - 1))
def test_env_keywords_are_rejected_with_their_name_and_both_envs_agree(kwargs: dict, seed: int) -> None:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # speeds above divergence warn by design
        try:
            single = TwoPlateWingEnv(**kwargs)
        except (ValueError, TypeError) as exc:
            assert _named(exc, kwargs), f"{exc!r} does not name any of {sorted(kwargs)}"
            with pytest.raises((ValueError, TypeError)):
                TwoPlateWingVectorEnv(1, **kwargs)
            return
        vector = TwoPlateWingVectorEnv(1, **kwargs)
    try:
        obs, _ = single.reset(seed=seed)
    except (ValueError, TypeError) as exc:  # e.g. spreads too wide for any valid wing
        assert _named(exc, kwargs) or "uncertainty" in str(exc)
        with pytest.raises((ValueError, TypeError)):
            vector.reset(seed=seed)
        return
    vobs, _ = vector.reset(seed=seed)
    np.testing.assert_array_equal(vobs[0], obs)
    rng = np.random.default_rng(seed)
    n = single.action_space.shape[0]
    for _ in range(25):
        a = rng.uniform(-2, 2, n).astype(np.float32)
        obs, reward, terminated, _, _ = single.step(a)
        vobs, vrew, vterm, _, _ = vector.step(a[None])
        np.testing.assert_array_equal(vobs[0], obs)
        assert vrew[0] == pytest.approx(reward, rel=1e-9, abs=1e-12) or (math.isinf(reward) and math.isinf(vrew[0]))
        assert bool(vterm[0]) == terminated
        if terminated:
            break


# --- keyword types, from the declaration ----------------------------------------------------------
#: A valid value of every keyword and the keywords it needs (``test_valid_examples_cover_every_keyword``
#: holds this table to EnvConfig's declaration, so a new keyword cannot be left out).
VALID: dict[str, tuple[Any, dict[str, Any]]] = {
    "params": ("fig3", {}),
    "aero": ("quasi-steady", {}),
    "unsteady": ({"b1": 0.1, "downwash_x": 0.05}, {"aero": "unsteady"}),
    "flow_speed": ([0.2, 0.4], {}),
    "observe_flow_speed": (True, {}),
    "flow_speed_bias": ([-0.1, 0.1], {"observe_flow_speed": True}),
    "dt": (0.05, {}),
    "episode_length": (20.0, {}),
    "actuated": (["phi1", "theta1"], {}),
    "max_torque": ([0.2, 0.3, 0.2, 0.1], {}),
    "Q": ([1.0, 1.0, 2.0, 1.0, 0.5, 0.5, 0.5, 0.5], {}),
    "R": ([[0.1, 0.0, 0.0, 0.0], [0.0, 0.1, 0.0, 0.0], [0.0, 0.0, 0.2, 0.0], [0.0, 0.0, 0.0, 0.1]], {}),
    "init_scale": ([0.01, 0.1], {}),
    "angle_limit": (0.8, {}),
    "observation": ("angles", {}),
    "sensors": (
        [{"type": "accel", "plate": 2, "x": 0.1, "y": 0.5}, {"type": "rate", "dof": "theta1"}],
        {"observation": "sensors"},
    ),
    "observe_actuator": (True, {}),
    "actuator": ({"bandwidth": 5.0, "rate_limit": [2.0, 2.0, 1.0, 1.0], "delay": 1}, {}),
    "obs_noise": ([0.01] * 8, {}),
    "gust": ({"type": "1-cosine", "amplitude": 0.05, "start": [1.0, 2.0], "length": 3.0}, {}),
    "uncertainty": ({"k1": 0.2, "g1": [0.9, 1.1]}, {}),
    "faults": ({"actuator": "theta1", "kind": "loss", "effectiveness": 0.5, "at": [1.0, 2.0]}, {}),
    "dynamics": ("nonlinear", {}),
    "cubic_stiffness": ({"g1": 2.0, "phi2": -1.0}, {"dynamics": "nonlinear"}),
    "freeplay": ({"theta1": 0.01}, {"dynamics": "nonlinear"}),
    "lift": ("stall", {"dynamics": "nonlinear"}),
    "stall_angle": (0.1, {"dynamics": "nonlinear", "lift": "stall"}),
    "substeps": (2, {"dynamics": "nonlinear"}),
    "render_mode": ("rgb_array", {}),
}
EXTRA = [("gust", {"type": "dryden", "intensity": 0.01, "scale": 5.0}, {})]


def _numeric(annotation: str) -> bool:
    """Does the declared type hold numbers (the checks must refuse strings and booleans for them)?"""
    return any(t in annotation for t in ("float", "int", "FloatArray", "Spread"))


def _leaves(value: Any, path: tuple = ()) -> list[tuple]:
    """Paths to the numbers inside a nested value (mapping keys, list indices)."""
    if isinstance(value, bool) or isinstance(value, str):
        return []
    if isinstance(value, (int, float)):
        return [path]
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in _leaves(v, (*path, k))]
    if isinstance(value, list):
        return [p for i, v in enumerate(value) for p in _leaves(v, (*path, i))]
    return []


def _replaced(value: Any, path: tuple, new: Any) -> Any:
    if not path:
        return new
    out = dict(value) if isinstance(value, dict) else list(value)
    out[path[0]] = _replaced(value[path[0]], path[1:], new)
    return out


def _bad_types() -> list[tuple[str, Any, dict[str, Any]]]:
    """For every keyword: each number inside its valid example as a numeric string, as True and as False,
    and the whole value in a wrong container; for the others a boolean or a number."""
    declared = {f.name: str(f.type) for f in fields(EnvConfig)}
    cases = []
    for name, value, context in [(n, v, c) for n, (v, c) in VALID.items()] + EXTRA:
        for path in _leaves(value):
            leaf = value
            for p in path:
                leaf = leaf[p]
            if isinstance(leaf, int) and not _numeric(declared[name]) and name != "sensors":
                continue
            for bad in (str(leaf), True, False, [leaf] if path else {"value": leaf}):
                if path and isinstance(bad, list) and isinstance(value, list):
                    continue  # (a list in a list: the shape check, not the type check)
                cases.append((name, _replaced(value, path, bad), context))
        if _numeric(declared[name]) and isinstance(value, list):  # a scalar for the list, as a string or bool
            cases += [(name, str(value[0]), context), (name, True, context)]
        if not _leaves(value):  # strings and booleans
            cases += [(name, 1, context), (name, 0.5, context)]
            cases.append((name, "True" if isinstance(value, bool) else True, context))
        if isinstance(value, dict):
            cases += [(name, [value], context), (name, "x", context)]
    return cases


def test_valid_examples_cover_every_keyword() -> None:
    assert sorted(VALID) == sorted(keywords())
    for name, value, context in [(n, v, c) for n, (v, c) in VALID.items()] + EXTRA:
        EnvConfig(**{**context, name: value})


@pytest.mark.parametrize(("name", "value", "context"), _bad_types(), ids=lambda v: repr(v)[:40])
def test_env_keywords_refuse_strings_booleans_and_wrong_containers(name: str, value: Any, context: dict) -> None:
    """Issue 30: obs_noise="0.1", obs_noise=True, max_torque="0.2", max_torque=True were accepted."""
    with pytest.raises((ValueError, TypeError)) as info:
        EnvConfig(**{**context, name: value})
    text = str(info.value)
    assert name in text and "must" in text, text


actions = st.one_of(
    st.lists(numbers, min_size=0, max_size=6),
    numbers,
    st.text(max_size=3),
    st.none(),
    st.lists(st.lists(numbers, max_size=4), max_size=2),
)
options = st.fixed_dictionaries(
    {},
    optional={
        "state": st.one_of(st.lists(numbers, max_size=9), values),
        "flow_speed": values,
        "seed": values,
        "params": values,
    },
)


@FUZZ
@given(actions, options)
def test_actions_and_reset_options_fail_alike_in_both_envs(action: object, opts: dict) -> None:
    single, vector = TwoPlateWingEnv(), TwoPlateWingVectorEnv(1)
    single.reset(seed=0)
    vector.reset(seed=0)
    try:
        obs = single.step(action)[0]
        ok = True
    except (ValueError, TypeError) as exc:
        assert "action" in str(exc)
        ok = False
    arr = np.asarray(action, dtype=object)
    if ok:
        vobs = vector.step(np.asarray(action, dtype=float).reshape(1, 4))[0]
        np.testing.assert_array_equal(vobs[0], obs)
    elif arr.shape == (4,):
        with pytest.raises((ValueError, TypeError)):
            vector.step(np.asarray(action, dtype=float).reshape(1, 4))
    try:
        single.reset(options=opts)
    except (ValueError, TypeError) as exc:
        assert "option" in str(exc) or any(k in str(exc) for k in opts)
        with pytest.raises((ValueError, TypeError)):
            vector.reset(options=opts)
        return
    vector.reset(options=opts)


def _cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, err.getvalue()


MALFORMED_YAML = [
    "{",
    "a: [1, 2",
    "TwoPlateWing-v0: {n_envs: -1}",
    "TwoPlateWing-v0: 7",
    "- just\n- a list",
    "TwoPlateWing-v0: {n_envs: 2, n_timesteps: 10, policy: MlpPolicy, gamma: 7}",
    "TwoPlateWing-v0: {n_envs: 2, n_timesteps: 10, policy: MlpPolicy, batch_size: sixty}",
    "TwoPlateWing-v0: {n_envs: 2, n_timesteps: 10, policy: MlpPolicy, n_steps: -5}",
    "TwoPlateWing-v0: {n_envs: 2, n_timesteps: 10, policy: nope.Policy}",
    "sets: {quick: {tracks: ideal}}\ntracks: {}",
    "sets: {q: {tracks: [nope]}}\ntracks: {}",
    "tracks: {t: {env: {dt: -1}}}\nsets: {q: {tracks: [t], grid: {speed_factors: [2, 2], "
    "max_torques: [0.2], init_scales: [0.05]}}}",
    "\x00\x01",
    "",
]
ARGS = st.one_of(
    st.text(max_size=6),
    st.sampled_from(
        ["-1", "0", "nan", "inf", "1e400", "abc", "k1=", "=1", "k1=-1", "fig9", "1e-9", "2", "--", "k9=1", "/"]
    ),
)
COMMANDS = [
    ["analyze", "--u-max"],
    ["analyze", "--n-grid"],
    ["analyze", "--param"],
    ["analyze", "--preset"],
    ["analyze", "--uncertainty"],
    ["analyze", "--samples"],
    ["lqr", "--flow-speed"],
    ["lqr", "--dt"],
    ["lqr", "--max-torque"],
    ["lqr", "--param"],
    ["reproduce", "--n-speeds"],
    ["inspect"],
    ["benchmark", "--set"],
    ["train", "--timesteps"],
    ["train", "--seed"],
    ["report"],
]


@pytest.mark.slow
@FUZZ
@given(st.sampled_from(COMMANDS), ARGS)
def test_cli_argument_values_exit_2_with_one_line(command: list[str], value: str) -> None:
    if value in ("2",) and command[-1] in ("--n-grid", "--n-speeds", "--samples", "--timesteps", "--seed"):
        return  # valid values would run the command for real
    if command[0] in ("inspect", "report") or command == ["benchmark", "--set"]:
        argv = (
            [*command, value or "x"]
            if command[0] != "benchmark"
            else [*command, value or "x", "--out", "/nonexistent-dir/x"]
        )
    elif command[0] == "reproduce":
        argv = ["reproduce", "--out", "/nonexistent-dir/x", "--n-speeds", value]
    elif command[0] == "train":
        argv = ["train", "--scenario", "nope", *command[1:], value]
    else:
        argv = [*command, value]
    code, err = _cli(argv)
    if code == 0:
        return  # the value was valid after all (e.g. a preset name)
    assert code == 2, (argv, code, err)
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1] if err.strip() else ""
    assert last.startswith("flutter-env") and "error:" in last, (argv, err)


@pytest.mark.slow
@pytest.mark.parametrize("text", MALFORMED_YAML)
@pytest.mark.parametrize("command", ["train", "benchmark"])
def test_malformed_config_files_exit_2_with_one_line(tmp_path: Path, text: str, command: str) -> None:
    path = tmp_path / "bad.yml"
    path.write_text(text, encoding="utf-8", errors="surrogateescape")
    argv = [command, "--config", str(path), "--out", str(tmp_path / "out")]
    if command == "benchmark":
        argv += ["--set", "q"]
    code, err = _cli(argv)
    assert code == 2, (text, code, err)
    assert "Traceback" not in err and err.strip().splitlines()[-1].startswith(f"flutter-env {command}: error:")


def test_cli_paths_that_are_files_or_missing_say_so(tmp_path: Path) -> None:
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for argv in (
        ["reproduce", "--out", str(a_file / "sub")],
        ["inspect", str(tmp_path / "missing")],
        ["report", str(a_file)],
        ["benchmark", "--config", str(tmp_path / "missing.yml")],
    ):
        code, err = _cli(argv)
        assert code == 2 and "Traceback" not in err and "error:" in err.strip().splitlines()[-1], (argv, err)
