"""The ``flutter-env`` console script: its ``main`` and the whole command table.

The model commands (``analyze``, ``reproduce``) come from :mod:`flutter_env.commands`; the
control, training and benchmark commands are here. Each handler imports what it needs
when it runs, so that ``flutter-env analyze`` does not pay for python-control, torch or
Stable-Baselines3. ``python -m agents`` is the same command line.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from typing import Any

from flutter_env import commands
from flutter_env.commands import add_model_arguments, number, params_from_args
from flutter_env.errors import InvalidParameterError

__all__ = ["build_parser", "main"]


def _cmd_lqr(args: argparse.Namespace) -> int:
    import numpy as np

    from agents.closed_loop import closed_loop_speeds
    from agents.controllers.lqr import LQRController, damping_table, rms_initial_torque
    from flutter_env.env import TwoPlateWingEnv

    params = params_from_args(args)
    env = TwoPlateWingEnv(
        params=params,
        flow_speed=args.flow_speed,
        max_torque=args.max_torque,
        dt=args.dt,
        init_scale=args.init_scale,
        actuated=args.actuated,
    )
    controller = LQRController.from_env(env)
    report = closed_loop_speeds(controller, u_max=args.u_max)
    table = damping_table(controller.closed_loop_eigenvalues, controller.dt)
    rms = rms_initial_torque(controller)
    result: dict[str, Any] = {
        "preset": args.preset,
        "flow_speed": args.flow_speed,
        "dt": args.dt,
        "max_torque": args.max_torque,
        "actuated": list(controller.actuated),
        "init_scale": args.init_scale,
        "K": controller.K.tolist(),
        "closed_loop_eigenvalues": [[row["re"], row["im"]] for row in table],
        "closed_loop_damping": table,
        "expected_cost": controller.expected_cost(),
        "rms_initial_torque_over_max": (rms / controller.max_torque).tolist(),
        "open_loop_flutter_speed": report.open_loop_flutter_speed,
        "closed_loop_flutter_speed": report.speeds.flutter_speed,
        "closed_loop_critical_speed": report.speeds.critical_speed,
        "closed_loop_instability": report.speeds.instability,
        "closed_loop_ratio": report.ratio,
        "u_max": args.u_max,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    np.set_printoptions(precision=4, suppress=True, linewidth=120)
    print(
        f"discrete LQR (control.dlqr) on the env's zero-order-hold model: preset {args.preset}, "
        f"u = {args.flow_speed:g}, dt = {args.dt:g}, weights Q dt, R dt"
    )
    print("gain K (torque = -K x; rows: actuators, columns: phi1 phi2 theta1 theta2 and rates):")
    print(controller.K)
    print("closed-loop eigenvalues z = eig(Ad - Bd K), with s = log(z)/dt:")
    print(f"  {'Re z':>10} {'Im z':>10} {'|z|':>8} {'wn':>8} {'zeta':>8}")
    for row in table:
        print(f"  {row['re']:10.5f} {row['im']:10.5f} {row['abs']:8.5f} {row['wn']:8.4f} {row['zeta']:8.4f}")
    print(f"expected cost E[x0' P x0] for init_scale {args.init_scale:g}: {result['expected_cost']:.6g}")
    print(
        "RMS initial torque / max_torque per actuator: "
        + ", ".join(
            f"{a} {v:.3f}" for a, v in zip(controller.actuated, result["rms_initial_torque_over_max"], strict=True)
        )
    )
    sp = report.speeds
    uf = report.open_loop_flutter_speed
    print(f"open-loop flutter speed: {uf if uf is None else f'{uf:.6f}'}")
    if sp.critical_speed is None:
        print(f"closed loop (this fixed gain) stable up to u_max = {args.u_max:g}")
    else:
        print(
            f"closed loop (this fixed gain): first instability {sp.instability} at u = {sp.critical_speed:.6f}"
            + (f" ({report.ratio:.2f} u_f)" if report.ratio else "")
            + f"; closed-loop flutter speed: {sp.flutter_speed}"
        )
    return 0


def _add_agent_commands(sub: Any) -> None:
    """Add the ``lqr`` command to the subparsers ``sub`` (the others come from their packages' ``commands``)."""
    p = sub.add_parser(
        "lqr",
        help="LQR baseline on the env's own model: gain, poles, cost, boundary",
        description="Discrete LQR (python-control dlqr) on the environment's zero-order-hold "
        "model with the reward's weights.",
    )
    add_model_arguments(p)
    p.add_argument("--flow-speed", type=number(low=0.0), default=0.3, help="design speed u (default 0.3)")
    p.add_argument("--max-torque", type=number(low=0.0, low_open=True), default=0.2, help="torque per unit action")
    p.add_argument(
        "--actuated",
        nargs="+",
        default=["phi1", "phi2", "theta1", "theta2"],
        choices=["phi1", "phi2", "theta1", "theta2"],
        help="actuated coordinates (default all)",
    )
    p.add_argument("--dt", type=number(low=0.0, low_open=True), default=0.1, help="step (default 0.1)")
    p.add_argument(
        "--init-scale",
        type=number(low=0.0),
        default=0.05,
        help="std of the initial angles for the expected cost (default 0.05)",
    )
    p.add_argument("--u-max", type=number(low=0.0, low_open=True), default=5.0, help="largest speed for the boundary")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_cmd_lqr)


def build_parser() -> argparse.ArgumentParser:
    """The whole ``flutter-env`` parser, every command's subparser added (the CLI reference is made from it)."""
    parser = argparse.ArgumentParser(
        prog="flutter-env",
        description="Flutter analysis and control benchmark of the Langthjem-Sugiyama two-plate wing.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    commands.add_commands(sub)  # analyze, lco, reproduce (the model layer's own)
    _add_agent_commands(sub)  # lqr
    from agents.benchmark import commands as benchmark
    from agents.controllers import commands as classical
    from agents.learning import commands as learning

    benchmark.add_commands(sub)  # benchmark, report
    classical.add_commands(sub)  # lqg, mpc, hinf
    learning.add_commands(sub)  # train, tune, inspect
    from agents.learning import datasets

    datasets.add_command(sub, _track_env)  # dataset (Minari)
    return parser


def _track_env(track: str) -> dict[str, Any]:
    """The training env keywords of a quick-set benchmark track (``flutter-env dataset --track``)."""
    from agents.benchmark.config import load_benchmark

    tracks = {t.name: t for t in load_benchmark(None, "quick").tracks}
    if track not in tracks:
        raise InvalidParameterError(f"--track must be one of {sorted(tracks)}, got {track!r}")
    return tracks[track].training_kwargs()


def main(argv: Sequence[str] | None = None) -> int:
    """The ``flutter-env`` console script."""
    return commands.run(build_parser(), argv)
