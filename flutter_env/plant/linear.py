"""The linear plant a controller designs on: the exact discrete matrices that the step applies.

For an environment configuration at one flow speed, :class:`LinearModel` is

.. math::

    z_{k+1} = A_d z_k + B_d \\tau^{cmd}_k + G_d w_k, \\qquad y_k = C z_k \\;(+\\, \\text{noise}),

with the state ``z`` ordered as

1. the wing's states ``x``: the 8 structural states ``[q, q']``, then, for ``aero="unsteady"``, the
   4 lag states of the lift (:data:`flutter_env.model.LAG_NAMES`, lagged downwash velocities);
2. the actuator states: the applied torques (the lag's state, with an actuator bandwidth),
   then the inputs *held* over the previous step where an observation feeds them through
   (the actuator input ``v`` for accelerometers without a lag, or observed torques; the
   gust ``w`` for accelerometers with a gust);
3. the delay states: the ``d`` commands not yet applied, newest first.

All of them are zero at a reset but ``x``. The input is the *commanded* torque
``max_torque * action`` (the reward's torque); ``w`` the gust, held over a step; the
outputs are the noise-free observation channels (without the flow speed), with ``D = 0``:
what an accelerometer feeds through is a held state. The rate limit and the torque limit
are not part of it (nonlinearities); without them an episode follows it exactly.
``to_control()`` gives the python-control ``StateSpace`` (discrete, with ``dt``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flutter_env.arrays import FloatArray
from flutter_env.model import N_STATE, DiscreteStateSpace, StateSpace
from flutter_env.params import WingParams
from flutter_env.plant.gusts import DrydenGust, DrydenMatrices, dryden_matrices

__all__ = ["LinearModel", "assemble_linear_model"]


@dataclass(frozen=True)
class LinearModel:
    """The environment's linear plant at one flow speed (see the module docstring).

    Attributes
    ----------
    continuous:
        The wing's model ``x' = A x + B tau + G w`` (8 states, 12 with the lag states of
        ``aero="unsteady"``; torques in the model's units).
    discrete:
        The whole discrete plant: ``Ad`` (nz, nz), ``Bd`` (nz, n), ``Gd`` (nz, 1); for an ideal
        actuator and the state observed, the zero-order hold of ``continuous``.
    C:
        (p, nz) output matrix of the observation channels.
    noise_std:
        (p,) measurement noise standard deviation of each channel.
    Q, R:
        Reward weights on ``z`` (``Q`` on ``[q, q']``, zero elsewhere) and on the commanded torque:
        ``reward = -dt (z' Q z + tau' R tau)``.
    dt, max_torque, flow_speed, params:
        Step, torque per unit action (n,), speed and the wing of this model.
    state_names, output_names, input_names:
        Names of ``z``, ``y`` and the torque inputs.
    gust:
        ``"none"``, ``"1-cosine"`` or ``"dryden"``; ``dryden`` the discretized filter
        (``g+ = Phi g + L eta``, ``w = c g``) for a turbulence model.
    """

    continuous: StateSpace
    discrete: DiscreteStateSpace
    C: FloatArray
    noise_std: FloatArray
    Q: FloatArray
    R: FloatArray
    dt: float
    max_torque: FloatArray
    params: WingParams
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    gust: str = "none"
    dryden: DrydenMatrices | None = field(default=None, repr=False)

    @property
    def flow_speed(self) -> float:
        return self.continuous.flow_speed

    @property
    def actuated(self) -> tuple[str, ...]:
        return self.continuous.actuated

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(f"tau_{a}" for a in self.actuated)

    @property
    def n_states(self) -> int:
        return self.discrete.Ad.shape[0]

    @property
    def D(self) -> FloatArray:
        return np.zeros((self.C.shape[0], len(self.actuated)))

    def to_control(self, gust: bool | None = None) -> Any:
        """A discrete ``control.StateSpace`` with ``dt``: inputs the torques (and ``w`` when the env has a gust).

        ``gust`` forces the gust input in (``True``) or out (``False``).
        """
        import control

        with_gust = (self.gust != "none") if gust is None else bool(gust)
        d = self.discrete
        B = np.hstack([d.Bd, d.Gd]) if with_gust else d.Bd
        inputs = list(self.input_names) + (["w"] if with_gust else [])
        # python-control reserves '.' in signal names (for subsystems): it becomes '_'
        outputs = [name.replace(".", "_") for name in self.output_names]
        return control.ss(
            d.Ad,
            B,
            self.C,
            np.zeros((self.C.shape[0], B.shape[1])),
            self.dt,
            states=list(self.state_names),
            inputs=inputs,
            outputs=outputs,
        )


def assemble_linear_model(cfg: Any, params: WingParams, u: float, blocks: Any) -> LinearModel:
    """Build the :class:`LinearModel` of ``cfg`` at speed ``u`` from the step's plant blocks.

    ``blocks`` is :class:`flutter_env.plant.kernel.Blocks` (unbatched): the zero-order hold
    ``[x; tau]+ = Ad [x; tau] + Bd v + Gd w`` and the channels
    ``y = Cx x + Ctau tau + Dv v + Dw w``.
    """
    n, d = cfg.n_act, cfg.delay
    nxl = blocks.Ad.shape[0]
    held_v = bool(np.any(blocks.Dv != 0))
    held_w = cfg.gust is not None and bool(np.any(blocks.Dw != 0))
    nh = n * held_v + int(held_w)
    nz = nxl + nh + n * d
    Ad = np.zeros((nz, nz))
    Bd = np.zeros((nz, n))
    Gd = np.zeros((nz, 1))
    Ad[:nxl, :nxl] = blocks.Ad
    Gd[:nxl] = blocks.Gd
    # the actuator input v_k: the oldest delayed command, or the command itself
    if d:
        v_row = np.zeros((n, nz))
        oldest = nxl + nh + n * (d - 1)
        v_row[:, oldest : oldest + n] = np.eye(n)
        v_in = np.zeros((n, n))
    else:
        v_row = np.zeros((n, nz))
        v_in = np.eye(n)
    Ad[:nxl] += blocks.Bd @ v_row
    Bd[:nxl] = blocks.Bd @ v_in
    h = nxl
    if held_v:
        Ad[h : h + n] = v_row
        Bd[h : h + n] = v_in
        h += n
    if held_w:
        Gd[h, 0] = 1.0
        h += 1
    if d:  # newest first: the command enters the first slot, every slot moves one on
        Bd[h : h + n] = np.eye(n)
        for i in range(1, d):
            Ad[h + i * n : h + (i + 1) * n, h + (i - 1) * n : h + i * n] = np.eye(n)
    p, nx = blocks.Cx.shape
    C = np.zeros((p, nz))
    C[:, :nx] = blocks.Cx
    if cfg.lag:
        C[:, nx:nxl] = blocks.Ctau
    if held_v:
        C[:, nxl : nxl + n] = blocks.Dv
    if held_w:
        C[:, nxl + n * held_v] = blocks.Dw[:, 0]
    Q = np.zeros((nz, nz))
    Q[:N_STATE, :N_STATE] = cfg.Q
    names = list(cfg.state_names)
    names += [f"tau_{a}" for a in cfg.actuated] * int(cfg.lag)
    names += [f"held_v_{a}" for a in cfg.actuated] * int(held_v) + ["held_w"] * int(held_w)
    names += [f"delay{i + 1}_{a}" for i in range(d) for a in cfg.actuated]
    ss = blocks.continuous if blocks.continuous is not None else None
    assert ss is not None, "the linear model is built from an unbatched plant"
    discrete = DiscreteStateSpace(Ad, Bd, Gd, cfg.dt, float(u), cfg.actuated)
    for a in (Ad, Bd, Gd, C, Q):
        a.setflags(write=False)
    kind = "none" if cfg.gust is None else ("dryden" if isinstance(cfg.gust, DrydenGust) else "1-cosine")
    dryden = dryden_matrices(cfg.gust, float(u), cfg.dt) if isinstance(cfg.gust, DrydenGust) else None
    return LinearModel(
        ss,
        discrete,
        C,
        np.array(cfg.obs_noise),
        Q,
        cfg.R,
        cfg.dt,
        cfg.max_torque,
        params,
        tuple(names),
        cfg.channel_names,
        kind,
        dryden,
    )
