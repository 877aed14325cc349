"""Wings for the tests (a helper module, not a test module)."""

from __future__ import annotations

import numpy as np

from flutter_env.params import WingParams


def random_params(rng: np.random.Generator, aero: str = "paper") -> WingParams:
    """A random valid wing: span ratio, chord split, lift point, damping and stiffness over wide ranges."""
    l = rng.uniform(0.3, 2.5)
    a, b = rng.uniform(0.05, 0.6, size=2)
    return WingParams(
        l=l,
        a=a,
        b=b,
        gamma1=rng.uniform(0, 1),
        gamma2=rng.uniform(0, l),
        xi=rng.uniform(-b, a),
        chi=rng.uniform(0.1, 3),
        c1=rng.uniform(0, 0.3),
        c2=rng.uniform(0, 0.3),
        d1=rng.uniform(0, 0.3),
        d2=rng.uniform(0, 0.3),
        k1=rng.uniform(0.05, 2),
        k2=rng.uniform(0.05, 2),
        g1=rng.uniform(0.05, 2),
        g2=rng.uniform(0.05, 2),
        aero=aero,
    )
