"""``flutter-env inspect``: a trained policy analysed like a controller.

The policy is linearized at the equilibrium (:func:`agents.policy_io.linearize`)
into ``K_pi``; the shared eigen-analysis then gives the closed-loop eigenvalues
at the training speed and the closed-loop flutter speed of the learned
controller, beside the LQR designed on the same model.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from agents.closed_loop import closed_loop_speeds
from agents.controllers import LQRController, design_model
from agents.learning.policy_io import gain_function, linearize, load_policy

__all__ = ["inspect_run"]


def inspect_run(run_dir: str | Path, which: str = "best", u_max: float = 5.0) -> dict[str, Any]:
    """Linearized gain, closed-loop eigenvalues and boundaries of a run (JSON-ready)."""
    policy = load_policy(run_dir, which)
    s = policy.env_config
    lo, hi = s.flow_speed
    u = 0.5 * (lo + hi)  # the training speed (the middle of a sampled range)
    K_pi = linearize(policy, u)
    lqr = LQRController.from_env(s, flow_speed=u)
    d = design_model(s, u).discrete
    z = np.linalg.eigvals(d.Ad - d.Bd @ K_pi)
    learned = closed_loop_speeds(
        gain_function(policy) if s.observe_flow_speed else K_pi,
        s.params,
        actuated=s.actuated,
        dt=s.dt,
        u_max=u_max,
        n_grid=61 if s.observe_flow_speed else 201,
    )
    reference = closed_loop_speeds(lqr, u_max=u_max)
    return {
        "run_dir": str(run_dir),
        "which": which,
        "flow_speed": u,
        "K_pi": K_pi.tolist(),
        "K_lqr": lqr.K.tolist(),
        "gain_distance": float(np.linalg.norm(K_pi - lqr.K) / np.linalg.norm(lqr.K)),
        "closed_loop_eigenvalues": [[float(v.real), float(v.imag)] for v in z],
        "spectral_radius": float(np.abs(z).max()),
        "lqr_spectral_radius": float(np.abs(lqr.closed_loop_eigenvalues).max()),
        "open_loop_flutter_speed": learned.open_loop_flutter_speed,
        "closed_loop_flutter_speed": learned.speeds.flutter_speed,
        "closed_loop_critical_speed": learned.speeds.critical_speed,
        "closed_loop_instability": learned.speeds.instability,
        "closed_loop_ratio": learned.ratio,
        "lqr_closed_loop_critical_speed": reference.speeds.critical_speed,
        "u_max": u_max,
    }
