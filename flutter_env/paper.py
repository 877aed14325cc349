"""What Langthjem & Sugiyama (2011) print, kept apart from the model for comparison.

:func:`printed_eq16` is eq. (16) exactly as printed (one misprinted entry, see
``docs/paper_errata.md``); :data:`SECTION5_STATEMENTS` holds the numbers and
statements of the paper's Section 5, which ``flutter-env reproduce`` sets
beside ours. Nothing in the model or the environment uses this module.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flutter_env.model import check_flow_speed
from flutter_env.params import WingParams

__all__ = ["SECTION5_STATEMENTS", "printed_eq16"]

#: Section 5 of the paper: approximate onset speeds read by its authors and the
#: character they give the flutter mode.
SECTION5_STATEMENTS: dict[str, dict[str, Any]] = {
    "fig2": {
        "flutter_speed": 0.55,
        "dominant": "bending",
        "text": "Flutter is initiated at u ≈ 0.55 ... the flutter vibration will be dominated "
        "by the bending modes, due the low stiffness values k1 and k2.",
    },
    "fig3": {
        "flutter_speed": 0.15,
        "dominant": "torsion",
        "text": "Here, as illustrated by Fig. 3, flutter is initiated at u ≈ 0.15. In this case "
        "the flutter vibtations will be dominated by the torsional modes.",
    },
}


def printed_eq16(params: WingParams, u: float) -> dict[str, np.ndarray]:
    """``M``, ``C(u)``, ``K(u)`` of eq. (16) transcribed as printed.

    The entry ``C[3, 1]`` (theta2 row, phi2' column) is printed as
    ``chi u l xi gamma2 l (a + b)``, one factor ``l`` more than eq. (14) and the
    derivation give. ``K[3, 3]`` appears as ``2g - ...`` in the text layer of the
    paper, read here as ``g2`` (a subscript displaced in typesetting).
    """
    u = float(check_flow_speed(u))
    p = params
    l, a, b, s = p.l, p.a, p.b, p.a + p.b
    chi, g1, g2, xi = p.chi, p.gamma1, p.gamma2, p.xi
    q2 = a * a + b * b - a * b
    M = np.array(
        [
            [2 * (1 / 3 + l), l**2, -(a - b) / 2, -l * (a - b)],
            [l**2, 2 / 3 * l**3, 0, -(l**2) * (a - b) / 2],
            [-(a - b) / 2, 0, 2 / 3 * q2, 0],
            [-l * (a - b), -(l**2) * (a - b) / 2, 0, 2 / 3 * l * q2],
        ]
    )
    C = np.array(
        [
            [p.c1 - chi * u * (g1**2 + l) * s, -chi * u * g2 * l * s, 0, 0],
            [-chi * u * g2 * l * s, p.c2 - chi * u * g2**2 * l * s, 0, 0],
            [chi * u * g1 * xi * s, 0, p.d1, 0],
            [chi * u * xi * l * s, chi * u * l * xi * g2 * l * s, 0, p.d2],
        ]
    )
    K = np.array(
        [
            [p.k1, 0, chi * u**2 * g1 * s, chi * u**2 * l * s],
            [0, p.k2, 0, chi * u**2 * l * g2 * s],
            [0, 0, p.g1 - chi * u**2 * xi * s, 0],
            [0, 0, 0, p.g2 - chi * u**2 * xi * l * s],
        ]
    )
    return {"M": M, "C": C, "K": K}
