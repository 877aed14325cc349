"""Classical controllers and the LQG cloned by DAgger (no RL) on held-out episodes of the sensor env, against the LQG.

    python scripts/distill_sensors.py --episodes 500 --seeds 0-4 --out docs/learning/sensors-distill/clone.json

Prints one line per method (total and mean per-episode cost ratio against the LQG on the same
episodes, the stabilized share, the seconds it took) and writes them as JSON. The clone is
DAgger (2 rounds of 256 episodes of 300 steps) into a linear policy of the last 8 readings and 8
own actions (agents.learning.distill), one per seed (the seed moves the distillation episodes).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from agents.controllers.lqg import LQGController
from agents.evaluation import TEST_SEED, episode_metrics, rollout
from agents.learning.distill import DISTILL_SEED, HistoryPolicy, dagger, make_expert
from agents.learning.memory import HistorySpec
from agents.learning.seeds import parse_seeds
from flutter_env.plant.config import EnvConfig

ENV = {"observation": "sensors", "obs_noise": 0.01}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    ref = rollout(make_expert("lqg", ENV), episodes=args.episodes, seed=TEST_SEED, env_kwargs=ENV)
    rows = []

    def score(name: str, controller: object, seconds: float, seed: int | None = None) -> None:
        batch = rollout(controller, episodes=args.episodes, seed=TEST_SEED, env_kwargs=ENV)
        m = episode_metrics(batch, ref.cost)
        row = {
            "method": name,
            "seed": seed,
            "total_cost_ratio": m["total_cost_ratio"],
            "mean_cost_ratio": m["cost_ratio_vs_lqr"],
            "stabilized": m["stabilized_rate"],
            "seconds": seconds,
        }
        rows.append(row)
        print(
            f"{name:38s} seed {seed!s:4s} total {row['total_cost_ratio']:.4f} mean {row['mean_cost_ratio']:.4f} "
            f"stabilized {row['stabilized']:.3f} {seconds:.1f} s",
            flush=True,
        )

    config = EnvConfig(**ENV)
    for name, build in (
        ("LQG (reference)", lambda: make_expert("lqg", ENV)),
        ("LQG, transient Kalman gains", lambda: make_expert("lqg-transient", ENV)),
        ("LQG, force_noise 0.0075", lambda: LQGController.from_env(config, force_noise=0.0075)),
        ("LQG, force_noise 0.01", lambda: LQGController.from_env(config, force_noise=0.01)),
        ("H-infinity", lambda: make_expert("hinf", ENV)),
    ):
        t = time.perf_counter()
        controller = build()
        score(name, controller, time.perf_counter() - t)
    spec = HistorySpec(8, 8)
    for seed in parse_seeds(args.seeds):
        t = time.perf_counter()
        student, _, _ = dagger(
            make_expert("lqg", ENV),
            ENV,
            spec,
            iterations=2,
            episodes=256,
            steps=300,
            seed=DISTILL_SEED + 1_000_000 * seed,
        )
        score(
            "DAgger clone of the LQG (8+8 history)", HistoryPolicy(student, spec, 4, 4), time.perf_counter() - t, seed
        )
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(
            json.dumps({"episodes": args.episodes, "test_seed": TEST_SEED, "env": ENV, "rows": rows}, indent=2)
        )
    clones = [r["total_cost_ratio"] for r in rows if r["seed"] is not None]
    if clones:
        print(f"clone total cost ratios {np.min(clones):.4f}-{np.max(clones):.4f}")


if __name__ == "__main__":
    main()
