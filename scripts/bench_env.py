"""Environment speed, both sides measured in this run, ratios printed.

For each configuration of :data:`CONFIGS` (the env keywords of the benchmark's tracks,
``agents/configs/benchmark.yml``: ideal, realistic, uncertain with its air-data bias and the
observed speed it needs, nonlinear):

1. One ``TwoPlateWing-v0`` through ``gymnasium.make`` (with its default
   wrappers) against ``CartPole-v1`` through ``gymnasium.make``: steps/s.
2. ``gymnasium.make_vec(..., num_envs=4096, vectorization_mode="vector_entry_point")``
   against Gymnasium's ``CartPole-v1`` vector env with 4096 envs: env-steps/s.

Floors (single, vector; ``-`` none): default 0.8, 0.7; realistic -, 0.25; uncertain -, 0.25;
nonlinear -, 0.15. They are floors, not targets.

Actions are pre-drawn so that only the environments are timed; episodes reset
(or autoreset) as they end. Short timed rounds of the two sides alternate, and
each side's best round is reported, so that load from elsewhere on the machine
hits both alike; "paired" is the median over rounds of the ratio within a round
(the machine's speed drifts between rounds on a shared host, within one less). Run: ``python scripts/bench_env.py``.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import flutter_env  # noqa: F401  (registers TwoPlateWing-v0)

#: name -> (env keywords of the benchmark's track, single floor, vector floor); 0: no floor
CONFIGS = {
    "default": ({}, 0.8, 0.7),
    "realistic": (
        {
            "observation": "sensors",
            "obs_noise": 0.01,
            "actuator": {"bandwidth": 20.0, "rate_limit": 2.0, "delay": 1},
            "uncertainty": {"k1": 0.2, "g1": 0.2, "chi": 0.1, "c1": 0.5},
            "gust": {"type": "dryden", "intensity": 0.01, "scale": 5.0},
        },
        0.0,
        0.25,
    ),
    "uncertain": (
        {
            "uncertainty": {"k1": 0.2, "g1": 0.2, "chi": 0.1, "c1": 0.5},
            "flow_speed_bias": 0.02,
            "observe_flow_speed": True,
        },
        0.0,
        0.25,
    ),
    "nonlinear": ({"dynamics": "nonlinear", "lift": "stall", "stall_angle": 0.1}, 0.0, 0.15),
}


class SingleRunner:
    """One environment through ``gymnasium.make``; ``run(k)`` times ``k`` steps (resets included)."""

    def __init__(self, env_id: str, actions: list, **kwargs: object) -> None:
        self.env = gym.make(env_id, **kwargs)
        self.env.reset(seed=0)
        self.actions = actions
        self.i = 0

    def run(self, steps: int) -> float:
        env, actions, n = self.env, self.actions, len(self.actions)
        i = self.i
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(actions[i % n])
            i += 1
            if terminated or truncated:
                env.reset()
        rate = steps / (time.perf_counter() - t0)
        self.i = i
        return rate


class VectorRunner:
    """``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``; env-steps/s."""

    def __init__(self, env_id: str, num_envs: int, actions: np.ndarray, **kwargs: object) -> None:
        self.envs = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
        self.envs.reset(seed=0)
        self.actions = actions
        self.num_envs = num_envs
        self.i = 0

    def run(self, steps: int) -> float:
        envs, actions, n = self.envs, self.actions, len(self.actions)
        i = self.i
        t0 = time.perf_counter()
        for _ in range(steps):
            envs.step(actions[i % n])
            i += 1
        rate = steps * self.num_envs / (time.perf_counter() - t0)
        self.i = i
        return rate


def best_of(
    a: SingleRunner | VectorRunner, b: SingleRunner | VectorRunner, steps: int, rounds: int
) -> tuple[float, float, float]:
    """Alternate short timed rounds of the two sides: the best rate of each, and the median over
    rounds of the ratio of the two rates of a round (the two measured seconds apart)."""
    a.run(max(1, steps // 10))
    b.run(max(1, steps // 10))  # warm-up
    ra, rb = [], []
    for _ in range(rounds):
        ra.append(a.run(steps))
        rb.append(b.run(steps))
    return max(ra), max(rb), float(np.median(np.array(ra) / np.array(rb)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="single-env steps per round")
    parser.add_argument("--vec-steps", type=int, default=100, help="vector steps per round")
    parser.add_argument("--num-envs", type=int, default=4096)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--only", nargs="+", choices=sorted(CONFIGS), default=list(CONFIGS))
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    N = args.num_envs
    wing_actions = list(rng.uniform(-1, 1, (1000, 4)).astype(np.float32))
    cart_actions = [int(v) for v in rng.integers(0, 2, 1000)]
    wing_va = rng.uniform(-1, 1, (16, N, 4)).astype(np.float32)
    cart_va = rng.integers(0, 2, (16, N))
    print(
        f"best of {args.rounds} alternating rounds; single: {args.steps} steps through gymnasium.make; vector: "
        f"{args.vec_steps} steps of make_vec(num_envs={N}, vectorization_mode='vector_entry_point'); random actions"
    )
    print("ratio: of the two best rates; paired: the median over rounds of a round's ratio")
    print(f"  {'configuration':12} {'TwoPlateWing-v0':>16} {'CartPole-v1':>14} {'ratio':>7} {'paired':>7} {'floor':>7}")
    for name in args.only:
        kwargs, t_single, t_vector = CONFIGS[name]
        wing, cart, paired = best_of(
            SingleRunner("TwoPlateWing-v0", wing_actions, **kwargs),
            SingleRunner("CartPole-v1", cart_actions),
            args.steps,
            args.rounds,
        )
        print(
            f"  {name + ' single':18} {wing:10,.0f} /s {cart:11,.0f} /s {wing / cart:7.2f} {paired:7.2f} "
            f"{t_single:>7.2f}"
        )
        wing, cart, paired = best_of(
            VectorRunner("TwoPlateWing-v0", N, wing_va, **kwargs),
            VectorRunner("CartPole-v1", N, cart_va),
            args.vec_steps,
            args.rounds,
        )
        print(
            f"  {name + ' vector':18} {wing:10,.0f} /s {cart:11,.0f} /s {wing / cart:7.2f} {paired:7.2f} "
            f"{t_vector:>7.2f}"
        )


if __name__ == "__main__":
    main()
