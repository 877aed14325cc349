"""A recurrent policy for the batched random search: a GRU over the readings and its own previous action.

:class:`GRUPolicy` is the recurrent actor of Ni, Eysenbach & Salakhutdinov (ICML 2022, "Recurrent
model-free RL can be a strong baseline for many POMDPs"): its memory is a GRU cell whose input
at step ``k`` is the current reading and the policy's own previous action,

.. math::

    x_k = [s\\, y_k,\\; s_a\\, a_{k-1}], \\qquad
    h_k = \\mathrm{GRU}(x_k, h_{k-1}), \\qquad
    a_k = \\mathrm{clip}(W_h h_k + W_x x_k\\; (+\\, b)),

``s`` the ``state_scale`` of the readings, ``s_a`` the ``action_scale`` of the action, ``h_0 = 0``
and ``a_{-1} = 0`` at an episode's start. The GRU cell is PyTorch's ``GRUCell`` with one bias, ``c``
on the update gate (``r = sigma(W_ir x + W_hr h)``, ``z = sigma(W_iz x + W_hz h + c)``,
``n = tanh(W_in x + r * (W_hn h))``, ``h' = (1 - z) n + z h``): at rest (zero readings, zero
action) ``h = 0`` stays and the torque is exactly zero, as for the linear policies of
:mod:`agents.learning.ars`, and ``c`` sets how long the cell remembers. Without it ``z = 1/2`` at
small signals and the state forgets in a step or two, shorter than the wing's periods and than
the 8 steps of history that a linear policy needs here; ``c`` starts spread evenly over
``[0, 4]`` (memories of ``1 / (1 - sigmoid(c))``, 2 to 56 steps; the "chrono" initialization of
Tallec & Ollivier 2018). The linear read-out of ``x_k`` beside ``h_k`` makes the policy at least
the memoryless linear policy of the reading and the previous action.

It is trained by :class:`~agents.learning.ars.BatchedARS`: the random search perturbs its flat
parameter vector, and every candidate's GRU runs in numpy over all the sub-environments of the
native vector env at once (:meth:`GRUPolicy.batched_gains` and :meth:`GRUPolicy.batched_actions`,
one batched matrix product per gate matrix and step), so training goes at the env's batched speed.
No gradient flows through time: what backpropagation through time costs a recurrent PPO
(sb3-contrib's ``RecurrentPPO`` makes ~600 env-steps/s here) does not arise.

ARS's ``zero_policy`` starts from zeros, where the GRU would be dead (with zero weights its state
stays zero, and a perturbation of its input and output weights changes the return only in second
order, which ARS's antithetic pairs cancel). For this policy the zero policy is its own start: the
recurrent weights drawn as PyTorch draws them (uniform in ``+-1/sqrt(hidden)``, from the run's seed),
the read-out zero, so the first policy applies no torque.

The saved policy acts through :class:`~agents.learning.policy_io.LearnedPolicy`, which carries
``(h, a)`` in ``predict``'s ``state`` and restarts it where ``episode_start`` is true
(:meth:`GRUPolicy.predict`). Configuration (``configs/ars.yml``)::

    policy: agents.learning.recurrent.GRUPolicy
    policy_kwargs: {hidden: 16, state_scale: 4.5, action_scale: 1.0}
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from torch import nn

from flutter_env.errors import InvalidParameterError
from flutter_env.validate import integer, real

__all__ = ["GRUPolicy", "GRUState"]

#: The largest hidden state accepted.
MAX_HIDDEN = 256
#: The update gate's biases start evenly spread over ``[0, MEMORY_INIT]``.
MEMORY_INIT = 4.0


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # (no overflow warnings for large |x|)


class GRUState:
    """The GRU's memory for ``n`` rows (episodes): the hidden state ``h`` (n, hidden) and the previous action
    ``a`` (n, n_act), with each row's weights (for a batched rollout of several candidates)."""

    def __init__(
        self, W_ih: np.ndarray, W_hh: np.ndarray, c: np.ndarray, W_out: np.ndarray, bias: np.ndarray | None, n: int
    ) -> None:
        self.W_ih, self.W_hh, self.c, self.W_out, self.bias = W_ih, W_hh, c, W_out, bias
        self.h = np.zeros((n, W_hh.shape[-1]))
        self.a = np.zeros((n, W_out.shape[-2]))

    @property
    def n(self) -> int:
        return int(self.h.shape[0])

    def restart(self, rows: np.ndarray) -> None:
        """Start the episodes of ``rows`` (a boolean mask) from zeros."""
        self.h[rows] = 0.0
        self.a[rows] = 0.0


class GRUPolicy(BasePolicy):
    """The recurrent actor of the module docstring, for :class:`~agents.learning.ars.BatchedARS`.

    Parameters
    ----------
    observation_space, action_space:
        The env's spaces (Box).
    hidden:
        Size of the GRU's state (1..256).
    state_scale:
        Factor on the readings before the GRU (> 0).
    action_scale:
        Factor on the previous action before the GRU (> 0).
    with_bias:
        A constant in the read-out (the torque at rest is then not zero).
    squash_output:
        ``tanh`` instead of clipping the read-out to the action box.
    """

    #: Carries a memory between steps: :class:`~agents.learning.policy_io.LearnedPolicy` passes ``state`` along.
    recurrent = True

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        hidden: int = 16,
        state_scale: float = 20.0,
        action_scale: float = 1.0,
        with_bias: bool = False,
        squash_output: bool = False,
    ) -> None:
        if not isinstance(action_space, spaces.Box) or not isinstance(observation_space, spaces.Box):
            raise InvalidParameterError("GRUPolicy needs Box observation and action spaces")
        super().__init__(observation_space, action_space, squash_output=bool(squash_output))
        self.hidden = integer("hidden", hidden, low=1, high=MAX_HIDDEN)
        self.state_scale = real("state_scale", state_scale, low=0.0, low_open=True)
        self.action_scale = real("action_scale", action_scale, low=0.0, low_open=True)
        self.with_bias = bool(with_bias)
        self.n_obs = int(np.prod(observation_space.shape))
        self.n_act = int(np.prod(action_space.shape))
        n_in = self.n_obs + self.n_act
        self.gru = nn.GRUCell(n_in, self.hidden, bias=False)  # weight_ih (3H, n_in), weight_hh (3H, H): r, z, n
        self.memory = nn.Parameter(th.linspace(0.0, MEMORY_INIT, self.hidden))  # c, the update gate's bias
        self.readout = nn.Linear(self.hidden + n_in, self.n_act, bias=self.with_bias)
        with th.no_grad():  # the zero policy: no torque until the search moves the read-out
            self.readout.weight.zero_()
            if self.readout.bias is not None:
                self.readout.bias.zero_()
        scale = np.concatenate([np.full(self.n_obs, self.state_scale), np.full(self.n_act, self.action_scale)])
        self.register_buffer("input_scale", th.as_tensor(scale, dtype=th.float32))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return dict(
            observation_space=self.observation_space,
            action_space=self.action_space,
            hidden=self.hidden,
            state_scale=self.state_scale,
            action_scale=self.action_scale,
            with_bias=self.with_bias,
            squash_output=self.squash_output,
        )

    # --- numpy: the batched rollout and the deployed policy ---------------------------------------
    def _split(self, weights: np.ndarray) -> tuple[np.ndarray, ...]:
        """The flat parameter vectors ``weights`` (C, n_params) as (C, ...) arrays, the input scale folded in:
        ``W_ih, W_hh, c, W_out, b`` (``b`` ``None`` without a bias)."""
        weights = np.asarray(weights, dtype=np.float64)
        weights = weights[None] if weights.ndim == 1 else weights
        out, start = {}, 0
        for name, p in self.named_parameters():  # (the order of parameters_to_vector)
            size = p.numel()
            out[name] = weights[:, start : start + size].reshape(-1, *p.shape)
            start += size
        if start != weights.shape[1]:
            raise InvalidParameterError(f"GRUPolicy has {start} parameters, got vectors of {weights.shape[1]}")
        scale = self.input_scale.cpu().numpy().astype(np.float64)
        W_out = out["readout.weight"].copy()
        W_out[:, :, self.hidden :] *= scale
        W_ih = out["gru.weight_ih"] * scale
        return W_ih, out["gru.weight_hh"], out["memory"], W_out, out.get("readout.bias")

    def batched_gains(self, weights: np.ndarray, candidate: np.ndarray) -> GRUState:
        """A fresh :class:`GRUState` for sub-environment ``i`` flying the parameter vector ``weights[candidate[i]]``
        (every row at an episode's start)."""
        candidate = np.asarray(candidate)
        W_ih, W_hh, c, W_out, bias = self._split(weights)
        rows = None if bias is None else bias[candidate]
        return GRUState(W_ih[candidate], W_hh[candidate], c[candidate], W_out[candidate], rows, len(candidate))

    def batched_actions(self, state: GRUState, obs: np.ndarray) -> np.ndarray:
        """One step of every row: the actions (n, n_act) for the readings ``obs`` (n, n_obs); ``state`` advances."""
        obs = np.asarray(obs, dtype=np.float64).reshape(state.n, -1)
        x = np.concatenate([obs, state.a], axis=1)
        H = self.hidden
        gi = np.matmul(state.W_ih, x[:, :, None])[:, :, 0]
        gh = np.matmul(state.W_hh, state.h[:, :, None])[:, :, 0]
        r = _sigmoid(gi[:, :H] + gh[:, :H])
        z = _sigmoid(gi[:, H : 2 * H] + gh[:, H : 2 * H] + state.c)
        n = np.tanh(gi[:, 2 * H :] + r * gh[:, 2 * H :])
        state.h = (1.0 - z) * n + z * state.h
        a = np.matmul(state.W_out, np.concatenate([state.h, x], axis=1)[:, :, None])[:, :, 0]
        if state.bias is not None:
            a += state.bias
        if self.squash_output:
            a = np.tanh(a)
        assert isinstance(self.action_space, spaces.Box)
        state.a = np.clip(a, self.action_space.low, self.action_space.high)
        return state.a.copy()

    def predict(  # type: ignore[override]
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, GRUState]:
        """The actions for ``observation`` (n, n_obs) or (n_obs,) and the advanced memory; ``state`` is the
        :class:`GRUState` of the last call (``None``: every row starts), rows with ``episode_start`` restart."""
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        obs = obs.reshape(1 if single else obs.shape[0], -1)
        n = obs.shape[0]
        if not isinstance(state, GRUState) or state.n != n:
            vector = th.nn.utils.parameters_to_vector(self.parameters()).detach().cpu().numpy()
            state = self.batched_gains(vector[None], np.zeros(n, dtype=np.int64))
        elif episode_start is not None:
            state.restart(np.broadcast_to(np.asarray(episode_start, dtype=bool), (n,)))
        actions = self.batched_actions(state, obs).astype(np.float32)
        return (actions[0] if single else actions), state

    # --- torch: SB3's interface (one step from rest) ---------------------------------------------------
    def forward(self, obs: th.Tensor) -> th.Tensor:
        """One step from an episode's start (``h = 0``, no previous action); acting carries memory:
        :meth:`predict`."""
        obs = obs.reshape(obs.shape[0], -1).float()
        x = th.cat([obs, th.zeros(obs.shape[0], self.n_act, dtype=obs.dtype)], dim=1) * self.input_scale
        H = self.hidden
        gi = x @ self.gru.weight_ih.T  # (from h = 0: the hidden-state products vanish)
        z = th.sigmoid(gi[:, H : 2 * H] + self.memory)
        h = (1.0 - z) * th.tanh(gi[:, 2 * H :])
        a = self.readout(th.cat([h, x], dim=1))
        return th.tanh(a) if self.squash_output else a

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self(observation)
