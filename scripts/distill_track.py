"""A benchmark track's scheduled LQG cloned by DAgger into one history-linear policy, scored as the benchmark scores.

    python scripts/distill_track.py --track sensors --episodes 50 --out docs/learning/sensors-distill/track.json

The student (the last 8 readings and 8 own actions, one linear gain for all speeds) is fitted on
the track's training env (its speed range, drawn per episode); each of the quick set's speeds
is then scored on the benchmark's matched episodes against the track's classical controllers
(designed at that speed), the total cost ratio against H-infinity (the track's reference).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from agents.benchmark.config import load_benchmark
from agents.benchmark.controllers import classical
from agents.evaluation import episode_metrics, rollout
from agents.learning.distill import HistoryPolicy, dagger, make_expert
from agents.learning.memory import HistorySpec
from flutter_env.plant.config import EnvConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--track", default="sensors")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--readings", type=int, default=8)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    bset = load_benchmark(None, "quick")
    track = {t.name: t for t in bset.tracks}[args.track]
    train_env = track.training_kwargs()
    spec = HistorySpec(args.readings, args.readings)
    cfg = EnvConfig(**train_env)
    t0 = time.perf_counter()
    student, _, log = dagger(make_expert("lqg", train_env), train_env, spec, iterations=2, episodes=256, steps=300)
    seconds = time.perf_counter() - t0
    print(f"DAgger of the scheduled LQG: {seconds:.1f} s, RMS errors {[round(e['rms_error'], 5) for e in log]}")
    rows = []
    for sc in track.scenarios():
        kw = track.env_kwargs(sc)
        seed = bset.seed
        ref = rollout(classical("hinf", track, sc, bset), episodes=args.episodes, seed=seed, env_kwargs=kw)
        for name, controller in (
            ("hinf", None),
            ("lqg", classical("lqg", track, sc, bset)),
            ("clone", HistoryPolicy(student, spec, cfg.obs_dim, cfg.n_act)),
        ):
            batch = ref if controller is None else rollout(controller, episodes=args.episodes, seed=seed, env_kwargs=kw)
            m = episode_metrics(batch, ref.cost)
            rows.append(
                {
                    "speed_factor": sc.factor,
                    "controller": name,
                    "total_cost_ratio": m["total_cost_ratio"],
                    "mean_cost_ratio": m["cost_ratio_vs_lqr"],
                    "stabilized": m["stabilized_rate"],
                }
            )
            print(
                f"{sc.factor:.1f} u_f {name:6s} total {m['total_cost_ratio']:.4f} "
                f"mean {m['cost_ratio_vs_lqr']:.4f} stabilized {m['stabilized_rate']:.3f}",
                flush=True,
            )
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(
            json.dumps(
                {"track": args.track, "episodes": args.episodes, "distill_seconds": seconds, "rows": rows}, indent=2
            )
        )


if __name__ == "__main__":
    main()
