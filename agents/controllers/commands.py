"""The ``flutter-env lqg``, ``mpc`` and ``hinf`` commands: design on the env's own model and print the analysis.

:func:`add_commands` adds them to an argparse subparsers object (``agents.cli`` wires them in); each
handler builds the env's configuration from the options (as ``flutter-env lqr`` does, plus the
observation, sensor noise, gust and actuator options), designs the controller and prints its gains,
poles, expected cost, loop margins at each actuator, closed-loop flutter speed and the stability
probability over drawn wings (``--draws 0`` skips it), or one JSON object with ``--json``. A usage
error is an ``InvalidParameterError`` or ``ControlDesignError``, printed as one line by
:func:`flutter_env.commands.run` (exit status 2).
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np

from flutter_env.commands import add_model_arguments, integer_arg, number, params_from_args
from flutter_env.model import DOF_NAMES

__all__ = ["add_commands", "env_kwargs_from_args"]


def _spread(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"--uncertainty takes NAME=SPREAD, got {text!r}")
    try:
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--uncertainty {name} needs a number, got {value!r}") from None


def _add_env_arguments(p: argparse.ArgumentParser) -> None:
    add_model_arguments(p)
    p.add_argument("--flow-speed", type=number(low=0.0), default=0.3, help="design speed u (default 0.3)")
    p.add_argument("--max-torque", type=number(low=0.0, low_open=True), default=0.2, help="torque per unit action")
    p.add_argument(
        "--actuated",
        nargs="+",
        default=list(DOF_NAMES),
        choices=list(DOF_NAMES),
        help="actuated coordinates (default all)",
    )
    p.add_argument("--dt", type=number(low=0.0, low_open=True), default=0.1, help="step (default 0.1)")
    p.add_argument(
        "--init-scale",
        type=number(low=0.0),
        default=0.05,
        help="std of the initial angles for the expected cost (default 0.05)",
    )
    p.add_argument(
        "--observation",
        default="state",
        choices=["state", "angles", "sensors"],
        help="what the env observes (default state; sensors: 4 accelerometers)",
    )
    p.add_argument("--obs-noise", type=number(low=0.0), default=0.0, help="sensor noise std (default 0)")
    p.add_argument("--observe-actuator", action="store_true", help="observe the applied torques too")
    p.add_argument(
        "--gust", default="none", choices=["none", "dryden"], help="Dryden turbulence (intensity 0.01, scale 5) or none"
    )
    p.add_argument("--bandwidth", type=number(low=0.0, low_open=True), default=None, help="actuator bandwidth")
    p.add_argument("--rate-limit", type=number(low=0.0, low_open=True), default=None, help="actuator rate limit")
    p.add_argument("--delay", type=integer_arg(low=0, high=50), default=0, help="actuator delay in steps")
    p.add_argument(
        "--u-max",
        type=number(low=0.0, low_open=True),
        default=5.0,
        help="largest speed for the closed-loop boundary (default 5)",
    )
    p.add_argument(
        "--n-grid",
        type=integer_arg(low=2, high=100_000),
        default=200,
        help="grid speeds of the closed-loop boundary search before bisection (default 200)",
    )
    p.add_argument(
        "--draws",
        type=integer_arg(low=0),
        default=1000,
        help="most wings drawn for the stability probability (default 1000; 0: skip)",
    )
    p.add_argument(
        "--tolerance",
        type=number(low=0.0, high=0.5),
        default=0.02,
        help="stop drawing wings once the 95 %% interval of the stability probability is within this "
        "of its centre (default 0.02; 0: all --draws)",
    )
    p.add_argument(
        "--uncertainty",
        action="append",
        type=_spread,
        metavar="NAME=SPREAD",
        help="parameter spread for the stability probability, repeatable (default k1=0.2 g1=0.2 chi=0.1 c1=0.5)",
    )
    p.add_argument("--seed", type=integer_arg(low=0), default=0, help="seed of the drawn wings")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def env_kwargs_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The env keywords of the common options."""
    actuator: dict[str, Any] = {}
    if args.bandwidth is not None:
        actuator["bandwidth"] = args.bandwidth
    if args.rate_limit is not None:
        actuator["rate_limit"] = args.rate_limit
    if args.delay:
        actuator["delay"] = args.delay
    return {
        "params": params_from_args(args),
        "flow_speed": args.flow_speed,
        "max_torque": args.max_torque,
        "dt": args.dt,
        "init_scale": args.init_scale,
        "actuated": tuple(args.actuated),
        "observation": args.observation,
        "obs_noise": args.obs_noise,
        "observe_actuator": args.observe_actuator,
        "gust": {"type": "dryden"} if args.gust == "dryden" else None,
        "actuator": actuator or None,
    }


def _config(args: argparse.Namespace) -> Any:
    from flutter_env.plant.config import EnvConfig

    return EnvConfig(**env_kwargs_from_args(args))


def _uncertainty(args: argparse.Namespace) -> dict[str, float] | None:
    return dict(args.uncertainty) if args.uncertainty else None


def _number(x: Any) -> Any:
    """JSON-safe numbers: ``inf`` and ``nan`` as strings."""
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    if isinstance(x, complex):
        return [_number(x.real), _number(x.imag)]
    if isinstance(x, dict):
        return {k: _number(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_number(v) for v in x]
    if isinstance(x, np.ndarray):
        return _number(x.tolist())
    if isinstance(x, (np.floating, np.integer)):
        return _number(x.item())
    return x


class _Progress:
    """The analysis' progress on stderr (stdout keeps the result, and ``--json`` one object): a line when the
    part changes, or every few seconds at most within one."""

    def __init__(self, every: float = 3.0) -> None:
        import time

        self.clock = time.monotonic
        self.start = self.clock()
        self.last = -math.inf
        self.part = ""
        self.every = every

    def __call__(self, line: str) -> None:
        import sys

        now = self.clock()
        part = line.split(":")[0]
        if part == self.part and now - self.last < self.every:
            return
        self.part, self.last = part, now
        print(f"  [{now - self.start:5.0f} s] {line}", file=sys.stderr, flush=True)


def _analysis(controller: Any, args: argparse.Namespace) -> Any:
    from agents.controllers.margins import margins

    return margins(
        controller,
        uncertainty=_uncertainty(args),
        draws=args.draws,
        seed=args.seed,
        u_max=args.u_max,
        n_grid=args.n_grid,
        tolerance=args.tolerance,
        progress=_Progress(),
    )


def _print_eigenvalues(title: str, eigenvalues: Any, dt: float) -> None:
    from agents.controllers.lqr import damping_table

    print(f"{title} (z, with s = log(z)/dt):")
    print(f"  {'Re z':>10} {'Im z':>10} {'|z|':>8} {'wn':>8} {'zeta':>8}")
    with np.errstate(divide="ignore", invalid="ignore"):  # z = 0 (delay and held states): s = -inf
        rows = damping_table(eigenvalues, dt)
    for row in sorted(rows, key=lambda r: -r["abs"]):
        print(f"  {row['re']:10.5f} {row['im']:10.5f} {row['abs']:8.5f} {row['wn']:8.4f} {row['zeta']:8.4f}")


def _print_analysis(report: Any, u_max: float) -> None:
    m = report.loop
    print("loop broken at each actuator (the others closed):")
    print(f"  {'actuator':>8} {'GM low':>8} {'GM high':>8} {'PM deg':>8} {'disk a':>7} {'disk GM':>8} {'disk PM':>8}")
    for i, name in enumerate(m.actuated):
        print(
            f"  {name:>8} {m.gain_margin_lower[i]:8.3f} {m.gain_margin_upper[i]:8.3f} {m.phase_margin[i]:8.1f} "
            f"{m.disk_margin[i]:7.3f} {m.disk_gain_margin[i]:8.3f} {m.disk_phase_margin[i]:8.1f}"
        )
    if m.mimo_disk_margin is not None:
        print(
            f"  all actuators at once: disk margin {m.mimo_disk_margin:.3f} (gain x{m.mimo_disk_gain_margin:.3f}, "
            f"phase {m.mimo_disk_phase_margin:.1f} deg)"
        )
    b = report.boundary
    uf = b.open_loop_flutter_speed
    print(f"open-loop flutter speed: {uf if uf is None else f'{uf:.6f}'}")
    if b.flow_speed is None:
        print(f"closed loop (this controller) stable from u = {b.design_speed:g} up to u_max = {u_max:g}")
    else:
        ratio = f" ({b.ratio:.2f} u_f)" if b.ratio else ""
        print(
            f"closed loop (this controller): first instability above u = {b.design_speed:g}: {b.kind} at "
            f"u = {b.flow_speed:.6f}{ratio} (to {b.tolerance:.1e})"
        )
    s = report.stability
    if s is not None:
        print(
            f"stability probability over {s.draws} wings {s.uncertainty} at u = {s.flow_speed:g}: "
            f"{s.share:.3f} ({s.stable}/{s.draws}, 95 % interval [{s.interval[0]:.3f}, {s.interval[1]:.3f}], "
            f"standard error {s.standard_error:.3f})"
        )


def _common(controller: Any, report: Any, args: argparse.Namespace) -> dict[str, Any]:
    return {
        "preset": args.preset,
        "env_kwargs": {k: (v.to_dict() if hasattr(v, "to_dict") else v) for k, v in env_kwargs_from_args(args).items()},
        "actuated": list(controller.actuated),
        **report.to_dict(),
    }


def _printed_json(args: argparse.Namespace, result: dict[str, Any]) -> bool:
    """With ``--json``: print ``result`` as one JSON object (True); else set numpy's print options for the text."""
    if args.json:
        print(json.dumps(_number(result), indent=2))
        return True
    np.set_printoptions(precision=4, suppress=True, linewidth=120)
    return False


def _cmd_lqg(args: argparse.Namespace) -> int:
    from agents.controllers.lqg import LQGController

    config = _config(args)
    c = LQGController.from_env(config, force_noise=args.force_noise, transient=args.transient)
    report = _analysis(c, args)
    terms = c.cost_terms()  # gust none or Dryden: the options allow no other
    result = _common(c, report, args)
    result.update(
        {
            "K": c.K.tolist(),
            "estimate_names": list(c.estimate_names),
            "M": c.kalman.M.tolist(),
            "regulator_eigenvalues": c.regulator_eigenvalues,
            "estimator_eigenvalues": c.estimator_eigenvalues,
            "force_noise": c.kalman.force_noise,
            "measurement_noise": np.diag(c.kalman.V).tolist(),
            "transient_steps": 0 if c.kalman.gains is None else len(c.kalman.gains),
            "expected_cost": None if terms is None else terms,
        }
    )
    if _printed_json(args, result):
        return 0
    print(
        f"LQG on the env's model: preset {args.preset}, u = {args.flow_speed:g}, dt = {args.dt:g}, observation "
        f"{config.observation} {list(config.channel_names)}, obs_noise {args.obs_noise:g}, gust {args.gust}"
    )
    print(
        f"Kalman filter (control.dlqe): force_noise {c.kalman.force_noise:g}, measurement variances "
        f"{np.diag(c.kalman.V)}"
    )
    if c.kalman.gains is not None:
        print(
            f"transient gains from the initial distribution: {len(c.kalman.gains)} steps to the steady gain "
            "(the poles and margins below are the steady filter's)"
        )
    print(f"LQR gain K on the estimate {list(c.estimate_names)} (torque = -K zh):")
    print(c.K)
    _print_eigenvalues("regulator eigenvalues eig(A - B K)", c.regulator_eigenvalues, c.dt)
    _print_eigenvalues("estimator eigenvalues eig(A - A M C)", c.estimator_eigenvalues, c.dt)
    if terms is not None:  # pragma: no branch
        print(
            f"expected episode cost ({int(terms['steps'])} steps, no saturation): {terms['total']:.6g} "
            f"(LQR part tr(P X0) {terms['initial']:.6g}, estimation {terms['estimation']:.6g}, process "
            f"{terms['process']:.6g}; stationary per step {terms['stationary_per_step']:.3g})"
        )
    _print_analysis(report, args.u_max)
    return 0


def _cmd_mpc(args: argparse.Namespace) -> int:
    from agents.controllers.mpc import MPCController

    config = _config(args)
    c = MPCController.from_env(config, horizon=args.horizon, estimator=args.estimator, force_noise=args.force_noise)
    report = _analysis(c, args)
    bounds = ["|tau| <= max_torque"] + (["|tau_k - tau_k-1| <= rate_limit dt"] if c.rate_limit is not None else [])
    expected = c.lqg.expected_cost() if c.lqg is not None else config.init_scale_rms**2 * float(np.trace(c.P[:4, :4]))
    result = _common(c, report, args)
    result.update(
        {
            "horizon": c.horizon,
            "estimator": c.estimator,
            "constraints": bounds,
            "K": c.K.tolist(),
            "terminal_cost_P": c.P.tolist(),
            "unconstrained_expected_cost": expected,
        }
    )
    if _printed_json(args, result):
        return 0
    print(
        f"linear MPC (OSQP) on the env's model: preset {args.preset}, u = {args.flow_speed:g}, dt = {args.dt:g}, "
        f"horizon {c.horizon}, state from the {c.estimator}"
    )
    print(
        f"hard constraints: {', '.join(bounds)}; terminal cost: the LQR Riccati matrix (unconstrained: the "
        f"{'LQG' if c.lqg is not None else 'LQR'})"
    )
    print("LQR gain K of the unconstrained loop (torque = -K z):")
    print(c.K)
    fb = c.state_space()
    from agents.controllers.margins import closed_loop_matrix
    from flutter_env.plant.kernel import Kernel

    ev = np.linalg.eigvals(closed_loop_matrix(Kernel(config).linear_model(c.design_speed), fb))
    _print_eigenvalues("unconstrained closed-loop eigenvalues", ev, c.dt)
    print(f"expected cost of the unconstrained loop (init_scale {args.init_scale:g}): {expected:.6g}")
    print("margins and boundaries of the unconstrained loop:")
    _print_analysis(report, args.u_max)
    return 0


def _cmd_hinf(args: argparse.Namespace) -> int:
    from agents.controllers.hinf import HinfController

    config = _config(args)
    c = HinfController.from_env(
        config,
        uncertainty=_uncertainty(args),
        level=args.level,
        performance=args.performance,
        noise_weight=args.noise_weight,
        gamma_factor=args.gamma_factor,
        force_noise=args.force_noise,
    )
    report = _analysis(c, args)
    d = c.design
    result = _common(c, report, args)
    result.update(
        {
            "gamma": d.gamma,
            "gamma_opt": d.gamma_opt,
            "robust_gain": d.robust_gain,
            "weights": d.weights,
            "controller_order": c.Ak.shape[0],
            "closed_loop_eigenvalues": c.closed_loop_eigenvalues,
            "Dk": c.Dk.tolist(),
        }
    )
    if _printed_json(args, result):
        return 0
    print(
        f"H-infinity output feedback (SLICOT SB10AD via the bilinear transform) on the env's model: preset "
        f"{args.preset}, u = {args.flow_speed:g}, dt = {args.dt:g}, observation {config.observation}"
    )
    print(
        f"weights: spreads {d.weights['uncertainty']} at {d.weights['level']:g} sigma (ranks "
        f"{d.weights['ranks']}), performance {d.weights['performance']:g} x (Q dt, R dt)^1/2, noise "
        f"{d.weights['noise']}, force {d.weights['force_noise']:g}"
    )
    bound = 1 / d.robust_gain if d.robust_gain else math.inf
    print(
        f"gamma = {d.gamma:.6g} (gamma_opt {d.gamma_opt:.6g} x {d.weights['gamma_factor']:g}); uncertainty "
        f"channel ||T||_inf = {d.robust_gain:.4g}: stable for every ||Delta|| < {bound:.3g}"
    )
    print(f"controller order {c.Ak.shape[0]}; feedthrough Dk (torques x channels):")
    print(c.Dk)
    _print_eigenvalues("closed-loop eigenvalues (nominal)", c.closed_loop_eigenvalues, c.dt)
    _print_analysis(report, args.u_max)
    return 0


def add_commands(sub: Any) -> None:
    """Add ``lqg``, ``mpc`` and ``hinf`` to the argparse subparsers ``sub``."""
    p = sub.add_parser(
        "lqg",
        help="LQG (Kalman filter + LQR) on the env's own model: gains, poles, cost, margins",
        description="Steady-state Kalman filter (control.dlqe) with the env's noise and gust model "
        "and the LQR gain on its estimate; prints poles, the expected episode cost, loop margins, "
        "the closed-loop flutter speed and the stability probability under parameter spreads.",
    )
    _add_env_arguments(p)
    p.add_argument(
        "--force-noise",
        type=number(low=0.0),
        default=0.005,
        help="the filter's model-error allowance (torque std per step, default 0.005)",
    )
    p.add_argument(
        "--transient",
        action="store_true",
        help="time-varying Kalman gains from the initial distribution (default: the steady filter)",
    )
    p.set_defaults(run=_cmd_lqg)

    p = sub.add_parser(
        "mpc",
        help="linear MPC (OSQP) with torque and rate bounds: its unconstrained loop analysed",
        description="Linear MPC over the env's model with the torque bounds and the rate limit as "
        "hard constraints and the LQR Riccati matrix as terminal cost (unconstrained it is the "
        "LQR, or the LQG with a Kalman filter); prints the unconstrained loop's analysis.",
    )
    _add_env_arguments(p)
    p.add_argument("--horizon", type=integer_arg(low=1, high=500), default=20, help="horizon N (default 20)")
    p.add_argument(
        "--estimator",
        default="auto",
        choices=["auto", "observation", "kalman"],
        help="state from the observation or a Kalman filter (default auto)",
    )
    p.add_argument("--force-noise", type=number(low=0.0), default=0.005, help="the filter's allowance")
    p.set_defaults(run=_cmd_mpc)

    p = sub.add_parser(
        "hinf",
        help="H-infinity output feedback weighted for parameter spreads: gamma, margins",
        description="Discrete H-infinity design (SB10AD through the bilinear transform) with "
        "uncertainty channels built from the parameter spreads, the reward's weights and the "
        "sensor noise; prints gamma, poles, margins, the closed-loop flutter speed and the "
        "stability probability.",
    )
    _add_env_arguments(p)
    p.add_argument("--level", type=number(low=0.0), default=1.0, help="spreads in sigmas for the design (default 1)")
    p.add_argument(
        "--performance",
        type=number(low=0.0, low_open=True),
        default=1.0,
        help="weight on the reward's (Q dt, R dt)^1/2 (default 1)",
    )
    p.add_argument(
        "--noise-weight",
        type=number(low=0.0, low_open=True),
        default=10.0,
        help="weight on the sensor noise (default 10)",
    )
    p.add_argument(
        "--gamma-factor",
        type=number(low=1.0, low_open=True),
        default=2.0,
        help="suboptimal gamma = factor x gamma_opt (default 2)",
    )
    p.add_argument("--force-noise", type=number(low=0.0), default=0.005, help="force disturbance weight")
    p.set_defaults(run=_cmd_hinf)
