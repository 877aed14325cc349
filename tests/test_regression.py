"""Behaviour pinned before the episode-kernel restructuring: digests of seeded trajectories.

The digests below are of the code on main before the kernel landed (commit 4710905). Every
observation, reward and info value of the default env, and of every scenario of the
benchmark's quick set (single env and native vector env), must stay identical to 24
significant bits. (Digests of the exact bits, taken on one machine, failed on another with
the old code itself: the CPUs' BLAS kernels round a product's last bit differently, a few
1e-16 relative. These were computed by running commit 4710905 with one and with two BLAS
threads, which also differ in the last bits: the same digests, and today's code gives them.)
A change of the dynamics or the reward that is meant must bump the env's version and
these digests together.

One change of the random streams was meant: since the noise normals became a function of
each episode's key and step (:mod:`flutter_env.plant.noise`), the scenarios with Dryden
turbulence draw other (equally distributed) turbulence, pinned by ``TURBULENT`` from that
commit on; the others (``QUIET``) and the default env are still those of 4710905.
"""

from __future__ import annotations

import hashlib
import itertools

import gymnasium as gym
import numpy as np
import pytest

import flutter_env  # noqa: F401  (registers the id)
from flutter_env.vector_env import TwoPlateWingVectorEnv

# the quick set's flow speeds, pinned as values: u_f * (1.5, 2, 4, 6) for fig2
QUICK_SPEEDS = (0.22762693562017383, 0.30350258082689846, 0.6070051616537969, 0.9105077424806953)
QUICK_SCENARIOS = [
    {"params": "fig2", "flow_speed": u, "observe_flow_speed": True, "max_torque": m, "init_scale": s, "gust": g}
    for u, m, s, g in itertools.product(QUICK_SPEEDS, (10.0, 0.2, 0.05), (0.05, 0.2),
                                        (None, {"type": "dryden", "intensity": 0.01, "scale": 5.0}))
]


def _rounded(value: object) -> np.ndarray:
    """Floats to 24 significant bits (and below 1e-12 to 0): the last bits of a matrix product
    differ between CPUs (BLAS kernels), never by more than a few 1e-16 relative here."""
    a = np.asarray(value, dtype=np.float64)
    m, e = np.frexp(a)
    return np.where(np.abs(a) < 1e-12, 0.0, np.ldexp(np.round(m * 2.0**24) / 2.0**24, e))


def _feed(h: hashlib._Hash, value: object) -> None:
    if isinstance(value, dict):
        for key in sorted(value):
            h.update(key.encode())
            _feed(h, value[key])
    elif isinstance(value, np.ndarray):
        h.update(str(value.dtype).encode())
        h.update(np.ascontiguousarray(value if value.dtype.kind in "biu" else _rounded(value)).tobytes())
    elif isinstance(value, (bool, np.bool_)):
        h.update(b"T" if value else b"F")
    elif isinstance(value, (int, float, np.floating, np.integer)):
        h.update(_rounded(value).tobytes())
    else:
        raise TypeError(type(value))


def single_digest(kwargs: dict, steps: int = 300, seed: int = 5) -> str:
    h = hashlib.sha256()
    env = gym.make("TwoPlateWing-v0", **kwargs)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    _feed(h, obs)
    _feed(h, info)
    n = env.action_space.shape[0]
    for _ in range(steps):
        action = rng.uniform(-1.2, 1.2, n).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        for v in (obs, reward, terminated, truncated, info):
            _feed(h, v)
        if terminated or truncated:
            obs, info = env.reset()
            _feed(h, obs)
            _feed(h, info)
    return h.hexdigest()


def vector_digest(kwargs: dict, steps: int = 300, seed: int = 5, num_envs: int = 3) -> str:
    h = hashlib.sha256()
    envs = TwoPlateWingVectorEnv(num_envs, **kwargs)
    rng = np.random.default_rng(seed)
    obs, info = envs.reset(seed=seed)
    _feed(h, obs)
    _feed(h, info)
    n = envs.single_action_space.shape[0]
    for _ in range(steps):
        actions = rng.uniform(-1.2, 1.2, (num_envs, n)).astype(np.float32)
        for v in envs.step(actions):
            _feed(h, v)
    return h.hexdigest()


def scenarios_digest(turbulent: bool) -> str:
    """One digest of the single and vector env digests of the quick set's scenarios with (or without) turbulence."""
    h = hashlib.sha256()
    for kw in QUICK_SCENARIOS:
        if (kw["gust"] is not None) == turbulent:
            h.update(single_digest(kw, steps=120).encode())
            h.update(vector_digest(kw, steps=120).encode())
    return h.hexdigest()


DEFAULT_SINGLE = "f05d761bb854c315c59a2f7e383ff954ed2a8d7e759562ae5e1bc873616f0f5e"
DEFAULT_VECTOR = "8a727e3fdddcf4e6d3cf60362113fb6bf6f21290fea5a8e14e7a1e88a5f5d933"
QUIET = "60781133880696c3f47efc858b3e68d41e4460a496e3f699fed97249333babfe"  # commit 4710905 gives it too
TURBULENT = "ea4fc55e78e98c6023eace681d534490167214116b6a79a4bf79aa64d471dc27"  # from the counter-based noise on


def test_default_env_is_identical_to_before_the_kernel() -> None:
    assert single_digest({}) == DEFAULT_SINGLE
    assert vector_digest({}) == DEFAULT_VECTOR


@pytest.mark.slow
def test_benchmark_scenarios_are_identical_to_before_the_kernel() -> None:
    assert scenarios_digest(turbulent=False) == QUIET


@pytest.mark.slow
def test_turbulent_benchmark_scenarios_are_pinned() -> None:
    assert scenarios_digest(turbulent=True) == TURBULENT


if __name__ == "__main__":  # print the digests (to pin them)
    print("DEFAULT_SINGLE =", repr(single_digest({})))
    print("DEFAULT_VECTOR =", repr(vector_digest({})))
    print("QUIET =", repr(scenarios_digest(turbulent=False)))
    print("TURBULENT =", repr(scenarios_digest(turbulent=True)))
