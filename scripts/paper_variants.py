"""Flutter speeds of alternative readings of eq. (16), to look for the paper's u_f ~ 0.55 (Fig. 2).

Each variant changes one thing that a typesetting or coding slip could have
changed; the script prints the first onset of instability of each for both
presets. Run: ``python scripts/paper_variants.py``. Quoted in docs/paper_errata.md.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from flutter_env.model import damping_matrix, mass_matrix, stiffness_matrix
from flutter_env.paper import SECTION5_STATEMENTS, printed_eq16
from flutter_env.params import PRESETS, WingParams

Matrices = tuple[np.ndarray, np.ndarray, np.ndarray]


def _split(p: WingParams, u: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    C = damping_matrix(p, u)
    struct = np.diag([p.c1, p.c2, p.d1, p.d2])
    return mass_matrix(p), struct, C - struct, stiffness_matrix(p, u)


def ours(p: WingParams, u: float) -> Matrices:
    M, Cs, Ca, K = _split(p, u)
    return M, Cs + Ca, K


def as_printed(p: WingParams, u: float) -> Matrices:
    m = printed_eq16(p, u)
    return m["M"], m["C"], m["K"]


def aero_damping_flipped(p: WingParams, u: float) -> Matrices:
    M, Cs, Ca, K = _split(p, u)
    return M, Cs - Ca, K


def bending_aero_damping_flipped(p: WingParams, u: float) -> Matrices:
    M, Cs, Ca, K = _split(p, u)
    Ca = Ca.copy()
    Ca[:2, :2] *= -1
    return M, Cs + Ca, K


def no_aero_damping(p: WingParams, u: float) -> Matrices:
    M, Cs, _, K = _split(p, u)
    return M, Cs, K


def half_mass(p: WingParams, u: float) -> Matrices:  # T with the usual factor 1/2
    M, Cs, Ca, K = _split(p, u)
    return 0.5 * M, Cs + Ca, K


def transposed_C_and_K(p: WingParams, u: float) -> Matrices:
    M, Cs, Ca, K = _split(p, u)
    return M, (Cs + Ca).T, K.T


def diagonal_mass(p: WingParams, u: float) -> Matrices:
    M, Cs, Ca, K = _split(p, u)
    return np.diag(np.diag(M)), Cs + Ca, K


VARIANTS: dict[str, Callable[[WingParams, float], Matrices]] = {
    "ours (the derivation)": ours,
    "eq. (16) as printed": as_printed,
    "aerodynamic damping sign flipped": aero_damping_flipped,
    "bending aerodynamic damping flipped": bending_aero_damping_flipped,
    "no aerodynamic damping": no_aero_damping,
    "mass matrix halved (T with 1/2)": half_mass,
    "C and K transposed": transposed_C_and_K,
    "mass coupling dropped": diagonal_mass,
}


def first_instability(
    p: WingParams, build: Callable[[WingParams, float], Matrices], u_max: float = 3.0, n: int = 3001
) -> tuple[float, complex] | None:
    for u in np.linspace(0.0, u_max, n):
        M, C, K = build(p, float(u))
        A = np.block([[np.zeros((4, 4)), np.eye(4)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
        ev = np.linalg.eigvals(A)
        i = int(np.argmax(ev.real))
        if ev[i].real > 1e-12:
            return float(u), complex(ev[i])
    return None


def main() -> None:
    paper = {k: v["flutter_speed"] for k, v in SECTION5_STATEMENTS.items()}
    print(
        f"first unstable grid speed (step 0.001) and its eigenvalue; paper: fig2 ~ {paper['fig2']},"
        f" fig3 ~ {paper['fig3']}"
    )
    print(f"{'variant':40s} {'fig2':>24s} {'fig3':>24s}")
    for name, build in VARIANTS.items():
        cells = []
        for preset in ("fig2", "fig3"):
            r = first_instability(PRESETS[preset], build)
            cells.append("none <= 3" if r is None else f"u={r[0]:.3f} w={abs(r[1].imag):.3f}")
        print(f"{name:40s} {cells[0]:>24s} {cells[1]:>24s}")


if __name__ == "__main__":
    main()
