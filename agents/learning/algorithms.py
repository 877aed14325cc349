"""Stable-Baselines3 algorithms with the same updates, computed with fewer Python round trips.

:class:`FastPPO` is SB3's ``PPO`` whose ``train()`` makes exactly the same updates (the same
minibatches from the same permutations of numpy's global generator, the same losses,
clipping and optimizer steps: ``tests/test_learning.py`` checks the parameters after an
update are equal), but

- converts the rollout buffer to tensors once per update instead of once per minibatch;
- keeps the logged statistics as tensors and reduces them once at the end, instead of an
  ``.item()`` (and a numpy round trip for the KL estimate) per minibatch.

With the small networks of this problem a minibatch's Python overhead is as large as its
arithmetic (``scripts/bench_train.py``). A FastPPO zip is a PPO zip: ``PPO.load`` reads it.
"""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.utils import explained_variance
from torch.nn import functional as F

__all__ = ["FastPPO"]

_FIELDS = ("observations", "actions", "values", "log_probs", "advantages", "returns")


class FastPPO(PPO):
    """SB3's PPO (every argument the same) with a leaner :meth:`train`; see the module docstring."""

    def _flat_buffer(self) -> dict[str, th.Tensor]:
        """The rollout buffer flattened as ``RolloutBuffer.get`` does, as tensors (once per update)."""
        buf = self.rollout_buffer
        if not buf.generator_ready:
            for name in _FIELDS:
                buf.__dict__[name] = buf.swap_and_flatten(buf.__dict__[name])
            buf.generator_ready = True
        out = {name: th.as_tensor(np.asarray(buf.__dict__[name])) for name in _FIELDS}
        out["actions"] = out["actions"].float()
        for name in ("values", "log_probs", "advantages", "returns"):
            out[name] = out[name].flatten()
        return out

    def train(self) -> None:
        """One PPO update on the rollout buffer (SB3's ``PPO.train``, the same arithmetic)."""
        if not isinstance(self.action_space, spaces.Box) or self.rollout_buffer.__class__.__name__ != "RolloutBuffer":
            return super().train()
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        clip_range_vf = None
        if self.clip_range_vf is not None:
            clip_range_vf = self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]
        data = self._flat_buffer()
        n = self.rollout_buffer.buffer_size * self.rollout_buffer.n_envs
        batch_size = self.batch_size if self.batch_size is not None else n
        logs: dict[str, list[th.Tensor]] = {"pg": [], "value": [], "entropy": [], "clip": [], "kl": []}
        continue_training = True
        loss = th.zeros(())
        for epoch in range(self.n_epochs):
            indices = np.random.permutation(n)  # noqa: NPY002 - the draw RolloutBuffer.get makes, in the same order
            epoch_kl: list[th.Tensor] = []
            for start in range(0, n, batch_size):
                idx = th.as_tensor(indices[start : start + batch_size])
                obs, actions = data["observations"][idx], data["actions"][idx]
                old_values, old_log_prob = data["values"][idx], data["log_probs"][idx]
                advantages, returns = data["advantages"][idx], data["returns"][idx]
                values, log_prob, entropy = self.policy.evaluate_actions(obs, actions)
                values = values.flatten()
                if self.normalize_advantage and len(advantages) > 1:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
                ratio = th.exp(log_prob - old_log_prob)
                policy_loss_1 = advantages * ratio
                policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                policy_loss = -th.min(policy_loss_1, policy_loss_2).mean()
                if clip_range_vf is None:
                    values_pred = values
                else:
                    values_pred = old_values + th.clamp(values - old_values, -clip_range_vf, clip_range_vf)
                value_loss = F.mse_loss(returns, values_pred)
                entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
                with th.no_grad():
                    log_ratio = log_prob - old_log_prob
                    approx_kl = th.mean((th.exp(log_ratio) - 1) - log_ratio)
                    logs["pg"].append(policy_loss.detach())
                    logs["value"].append(value_loss.detach())
                    logs["entropy"].append(entropy_loss.detach())
                    logs["clip"].append(th.mean((th.abs(ratio - 1) > clip_range).float()))
                    epoch_kl.append(approx_kl)
                if self.target_kl is not None and float(approx_kl) > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl: {float(approx_kl):.2f}")
                    break
                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
            logs["kl"] = epoch_kl  # SB3 logs the last epoch's mean KL
            self._n_updates += 1
            if not continue_training:
                break
        self._log(logs, loss, clip_range, clip_range_vf)
        return None

    def _log(
        self, logs: dict[str, list[th.Tensor]], loss: th.Tensor, clip_range: float, clip_range_vf: float | None
    ) -> None:
        def mean(name: str) -> float:
            return float(th.stack(logs[name]).mean()) if logs[name] else float("nan")

        buf = self.rollout_buffer
        self.logger.record("train/entropy_loss", mean("entropy"))
        self.logger.record("train/policy_gradient_loss", mean("pg"))
        self.logger.record("train/value_loss", mean("value"))
        self.logger.record("train/approx_kl", mean("kl"))
        self.logger.record("train/clip_fraction", mean("clip"))
        self.logger.record("train/loss", float(loss.detach()))
        self.logger.record("train/explained_variance", explained_variance(buf.values.flatten(), buf.returns.flatten()))
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", float(th.exp(self.policy.log_std.detach()).mean()))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if clip_range_vf is not None:
            self.logger.record("train/clip_range_vf", clip_range_vf)
