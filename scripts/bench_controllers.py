"""Controller speed: a median MPC step (horizon 20, four torques, warm-started OSQP) against an LQR ``predict``.

Both sides are measured in this run, on the same single observations: the MPC drives one
``TwoPlateWing-v0`` through seeded episodes and, at every step, its ``predict`` and the LQR's
``predict`` on that observation are timed one after the other (``time.perf_counter`` around each
call), so that load from elsewhere on the machine hits both alike. Printed per scenario:

- the LQR's and the MPC's median step and their ratio (target <= 20): the MPC as shipped, which
  skips the QP when the LQR plan already satisfies every bound (exactly the QP's solution), and
- the median of the steps OSQP solved, and a second MPC (``shortcut=False``) that calls OSQP at
  every step, each against the same LQR medians.

Scenarios: the benchmark's saturated one (fig2 at 6 u_f, ``max_torque = 0.05``, ``init_scale =
0.2``) and the default env. Run: ``python scripts/bench_controllers.py [--episodes N]``.

``--table`` prints instead the comparison of the four designs (LQR, LQG, MPC, H-infinity) at 2 u_f
for the default env and for the default accelerometers with ``obs_noise = 0.01``: mean episode cost
on matched seeded episodes (``agents.evaluation.rollout`` + ``episode_metrics``, seeds from
``TEST_SEED``), loop margins, the closed-loop flutter speed and the stability probability over 1000
wings of the default spreads; and the saturated scenario, clipped LQR against MPC.

``--transient`` prints the steady against the transient Kalman filter of the LQG
(``LQGController.from_env(env, transient=True)``) on the benchmark's ``sensors`` track (default
accelerometers, ``obs_noise = 0.01``) at 2, 3 and 4 u_f: stabilized share, total and median cost
and settle time on matched seeded episodes (default 50).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import flutter_env  # noqa: F401  (registers TwoPlateWing-v0)
from agents.controllers import LQRController, MPCController

U_F = 0.15175129041344923  # open-loop flutter speed of fig2
SCENARIOS = {
    "saturated (6 u_f, max_torque 0.05, init_scale 0.2)": {
        "flow_speed": 6 * U_F,
        "max_torque": 0.05,
        "init_scale": 0.2,
    },
    "default (u = 0.3, max_torque 0.2, init_scale 0.05)": {},
}
TARGET = 20.0
#: Twice the default spreads, for a stability probability that tells the designs apart.
WIDE = {"k1": 0.4, "g1": 0.4, "chi": 0.2, "c1": 1.0}


def measure(kwargs: dict, episodes: int, shortcut: bool) -> dict[str, np.ndarray]:
    """Per-step times (s) of the MPC's and the LQR's ``predict`` along the MPC's own episodes."""
    env = gym.make("TwoPlateWing-v0", **kwargs)
    lqr = LQRController.from_env(env)
    mpc = MPCController.from_env(env, horizon=20, shortcut=shortcut)
    t_mpc, t_lqr, solved = [], [], []
    clock = time.perf_counter
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        mpc.reset()
        done = False
        while not done:
            before = mpc.stats["solved"] + mpc.stats["fallback"]
            t0 = clock()
            action, _ = mpc.predict(obs)
            t1 = clock()
            lqr.predict(obs)
            t2 = clock()
            t_mpc.append(t1 - t0)
            t_lqr.append(t2 - t1)
            solved.append(mpc.stats["solved"] + mpc.stats["fallback"] > before)
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
    return {
        "mpc": np.array(t_mpc),
        "lqr": np.array(t_lqr),
        "solved": np.array(solved),
        "fallback": np.array(mpc.stats["fallback"]),
    }


def _designs(kwargs: dict) -> dict[str, object]:
    from agents.controllers import HinfController, LQGController

    env = gym.make("TwoPlateWing-v0", **kwargs)
    out: dict[str, object] = {}
    if kwargs.get("observation", "state") == "state":
        out["LQR"] = LQRController.from_env(env)
    out["LQG"] = LQGController.from_env(env)
    out["MPC (N = 20)"] = MPCController.from_env(env, horizon=20)
    out["H-infinity"] = HinfController.from_env(env)
    return out


def table(episodes: int, draws: int) -> None:
    """The comparison table of the module docstring (markdown)."""
    from agents.controllers.margins import margins, stability_probability
    from agents.evaluation import TEST_SEED, episode_metrics, rollout

    cases = {
        "default env (whole state, no noise)": {"flow_speed": 2 * U_F},
        "default accelerometers, obs_noise 0.01": {"flow_speed": 2 * U_F, "observation": "sensors", "obs_noise": 0.01},
    }
    print(
        f"fig2 at u = 2 u_f = {2 * U_F:.6f}; {episodes} matched episodes (seeds {TEST_SEED}+i, T = 1000 steps, "
        f"max_torque 0.2, init_scale 0.05); stability over up to {draws} wings of k1 0.2, g1 0.2, chi 0.1, c1 0.5 "
        f"(log-normal spreads) and of twice those spreads (sequential: drawing stops once the 95 % interval "
        f"of the share is within 0.02 of its centre; the wings evaluated are in brackets)"
    )
    for name, kwargs in cases.items():
        print(f"\n{name}\n")
        print(
            "| design | mean J (± SE) | stabilized | disk margin per actuator (phi1, phi2, theta1, theta2) | "
            "all at once | min phase margin | closed-loop boundary | stable wings | stable wings, 2x spreads |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        for label, controller in _designs(kwargs).items():
            controller.reset()
            batch = rollout(controller, episodes=episodes, seed=TEST_SEED, env_kwargs=kwargs)
            m = episode_metrics(batch)
            se = batch.cost.std(ddof=1) / np.sqrt(batch.cost.size)
            r = margins(controller, draws=draws)
            lm, b, sp = r.loop, r.boundary, r.stability
            wide = stability_probability(controller, uncertainty=WIDE, draws=draws)
            disk = ", ".join(f"{a:.2f}" for a in lm.disk_margin)
            mimo = "—" if lm.mimo_disk_margin is None else f"{lm.mimo_disk_margin:.2f}"
            bound = "none up to 5" if b.flow_speed is None else f"{b.flow_speed:.3f} ({b.ratio:.2f} u_f, {b.kind})"
            extra = f" (gamma {controller.gamma:.3f})" if hasattr(controller, "gamma") else ""
            if hasattr(controller, "stats"):
                extra = f" ({controller.stats['solved']} QPs, {controller.stats['fallback']} fallbacks)"
            print(
                f"| {label}{extra} | {m['mean_cost']:.5f} ± {se:.5f} | {m['stabilized_rate']:.0%} | {disk} | {mimo} "
                f"| {min(lm.phase_margin):.1f}° | {bound} | {sp.share:.1%} ({sp.stable}/{sp.draws}) "
                f"| {wide.share:.1%} ({wide.stable}/{wide.draws}) |"
            )
    kw = SCENARIOS["saturated (6 u_f, max_torque 0.05, init_scale 0.2)"]
    print(f"\nsaturated scenario (6 u_f, max_torque 0.05, init_scale 0.2), {episodes} matched episodes\n")
    print("| design | stabilized | diverged | mean J | OSQP solves / fallbacks |")
    print("|---|---|---|---|---|")
    env = gym.make("TwoPlateWing-v0", **kw)
    for label, controller in (
        ("LQR (clipped)", LQRController.from_env(env)),
        ("MPC (N = 20)", MPCController.from_env(env, horizon=20)),
    ):
        m = episode_metrics(rollout(controller, episodes=episodes, seed=TEST_SEED, env_kwargs=kw))
        stats = getattr(controller, "stats", None)
        solves = "—" if stats is None else f"{stats['solved']} / {stats['fallback']}"
        print(f"| {label} | {m['stabilized_rate']:.1%} | {m['diverged_rate']:.1%} | {m['mean_cost']:.4f} | {solves} |")


def transient_table(episodes: int) -> None:
    """The steady against the transient Kalman filter (module docstring), markdown."""
    from agents.controllers import LQGController
    from agents.evaluation import TEST_SEED, episode_metrics, rollout

    print(
        f"sensors track (default accelerometers, obs_noise 0.01), fig2; {episodes} matched episodes per speed "
        f"(seeds {TEST_SEED}+i, T = 1000 steps, max_torque 0.2, init_scale 0.05)\n"
    )
    print(
        "| u/u_f | steady: stabilized | steady: sum J | steady: settle time | transient: stabilized "
        "| transient: sum J | transient: settle time | ratio of sums |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for factor in (2, 3, 4):
        kw = {"flow_speed": factor * U_F, "observation": "sensors", "obs_noise": 0.01}
        env = gym.make("TwoPlateWing-v0", **kw)
        row = []
        for transient in (False, True):
            controller = LQGController.from_env(env, transient=transient)
            batch = rollout(controller, episodes=episodes, seed=TEST_SEED, env_kwargs=kw)
            m = episode_metrics(batch)
            row.append((m["stabilized_rate"], float(batch.cost.sum()), m["settle_time"]))
        (s0, j0, t0), (s1, j1, t1) = row
        print(f"| {factor} | {s0:.0%} | {j0:.4f} | {t0:.1f} | {s1:.0%} | {j1:.4f} | {t1:.1f} | {j1 / j0:.3f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--episodes", type=int, default=5, help="seeded episodes per scenario (default 5; --table: 200)"
    )
    parser.add_argument("--table", action="store_true", help="print the comparison table instead")
    parser.add_argument("--transient", action="store_true", help="print the steady against the transient Kalman filter")
    parser.add_argument("--draws", type=int, default=1000, help="--table: wings drawn (default 1000)")
    args = parser.parse_args()
    if args.transient:
        transient_table(50 if args.episodes == 5 else args.episodes)
        return
    if args.table:
        table(200 if args.episodes == 5 else args.episodes, args.draws)
        return
    print("MPC horizon 20, 4 torques, OSQP warm started; single observations; median of per-step times")
    ok = True
    for name, kwargs in SCENARIOS.items():
        shipped = measure(kwargs, args.episodes, shortcut=True)
        forced = measure(kwargs, args.episodes, shortcut=False)
        lqr = float(np.median(shipped["lqr"]))
        mpc = float(np.median(shipped["mpc"]))
        qp = shipped["mpc"][shipped["solved"]]
        lqr_f = float(np.median(forced["lqr"]))
        mpc_f = float(np.median(forced["mpc"]))
        ratio = mpc / lqr
        ok &= ratio <= TARGET
        steps = shipped["mpc"].size
        print(f"{name}: {steps} steps, {shipped['solved'].mean():.1%} of them solved by OSQP")
        print(f"  LQR predict                      {lqr * 1e6:9.1f} us")
        print(f"  MPC step (as shipped)            {mpc * 1e6:9.1f} us   ratio {ratio:6.1f}   (target <= {TARGET:g})")
        if qp.size:
            print(
                f"  MPC steps solved by OSQP         {np.median(qp) * 1e6:9.1f} us   ratio {np.median(qp) / lqr:6.1f}"
                f"   ({qp.size} steps)"
            )
        print(
            f"  MPC with OSQP at every step      {mpc_f * 1e6:9.1f} us   ratio {mpc_f / lqr_f:6.1f}   (LQR "
            f"{lqr_f * 1e6:.1f} us in that run)"
        )
    print("target met" if ok else "target NOT met")


if __name__ == "__main__":
    main()
