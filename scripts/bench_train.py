"""Training throughput of PPO: env-steps per second of the learner on the native vector env.

    python scripts/bench_train.py                      # ~2 minutes on 2 cores
    python scripts/bench_train.py --legacy-rev 8423335 # also today's code, exported from git

Rows (each ``model.learn`` of ``--timesteps`` after a short warm-up, one torch thread, no
callbacks, so that only the training loop is timed):

- ``legacy config``: the PPO configuration shipped before the throughput work (32 envs x 128
  steps, minibatches of 1024, 10 epochs, 64x64 actor and critic) on the current code;
- ``legacy code`` (with ``--legacy-rev``): the same configuration on the code of that git
  revision, exported into a temporary folder and run in a subprocess: today's rate;
- ``default config``: the shipped ``configs/ppo.yml`` entry on the current code;
- ``fast scenario``: its ``TwoPlateWing-v0/fast`` entry (128 envs x 64 steps, 5 epochs);
- ``Pendulum-v1``: the default configuration on ``gymnasium.make_vec("Pendulum-v1", 32)``
  (Gymnasium's own vectorized env, same-step autoreset): what the learner costs on an env whose
  step is not batched;
- ``default, train()``: the whole ``flutter-env train`` loop of the default config with its
  matched-episode evaluations (and without the held-out test episodes after training).

The README's figure for today's loop is 13.4k steps/s (800k steps in 59.5 s, evaluations
included, on a quiet machine); the machine the script runs on may differ, hence the rows
measured side by side in one run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

#: The PPO entry of configs/ppo.yml before the throughput work (commit 8423335).
LEGACY = {
    "n_envs": 32,
    "n_steps": 128,
    "batch_size": 1024,
    "n_epochs": 10,
    "policy_kwargs": {"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "log_std_init": -3.0, "state_scale": 20.0},
}
README_RATE = 13_400.0
ROOT = Path(__file__).resolve().parents[1]


def _config(overrides: dict[str, Any] | None = None) -> Any:
    from agents.learning.config import TrainConfig, load_config

    data = load_config(None).to_dict()
    for key, value in (overrides or {}).items():
        data[key] = value
    return TrainConfig.from_dict(data)


def _rate(model: Any, timesteps: int) -> float:
    from agents.learning.train import _fast_distributions

    with _fast_distributions():  # as train() runs the loop
        model.learn(min(timesteps // 10, 20_000))  # warm-up: first calls, allocations
        start = time.perf_counter()
        model.learn(timesteps, reset_num_timesteps=False)
    return timesteps / (time.perf_counter() - start)


def _fast_overrides() -> dict[str, Any]:
    from agents.learning.config import load_config

    fast = load_config(None, scenario="fast").to_dict()
    return {k: fast[k] for k in ("n_envs", "n_steps", "batch_size", "n_epochs", "learning_rate")}


def flutter_rate(overrides: dict[str, Any] | None, timesteps: int) -> float:
    import torch

    from agents.learning.train import _policy_kwargs, make_training_env

    torch.set_num_threads(1)
    config = _config(overrides)
    env = make_training_env(config, 0)
    cls = config.policy_class()
    model = config.algorithm.cls()(
        cls, env, policy_kwargs=_policy_kwargs(config, cls), seed=0, device="cpu", **config.model_kwargs()
    )
    return _rate(model, timesteps)


def pendulum_rate(timesteps: int, n_envs: int = 32) -> float:
    import gymnasium as gym
    import torch
    from gymnasium.vector import AutoresetMode
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from agents.learning.vec_env import GymnasiumVecEnv

    torch.set_num_threads(1)
    config = _config()
    venv = gym.make_vec("Pendulum-v1", n_envs, vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})
    env: Any = VecMonitor(GymnasiumVecEnv(venv))
    env.seed(0)
    if config.normalize is not None:
        env = VecNormalize(env, gamma=float(config.hyperparams.get("gamma", 0.99)), **config.normalize)
    model = config.algorithm.cls()(
        config.policy_class(),
        env,
        policy_kwargs=config.resolved_policy_kwargs(),
        seed=0,
        device="cpu",
        **config.model_kwargs(),
    )
    return _rate(model, timesteps)


def train_rate(timesteps: int) -> float:
    from agents.learning.train import train

    os.environ.setdefault("FLUTTER_ENV_NO_TENSORBOARD", "1")
    with tempfile.TemporaryDirectory() as tmp:
        result = train(
            _config(), Path(tmp) / "run", timesteps=timesteps, progress_bar=False, test_episodes=0, checkpoint_freq=0
        )
    return timesteps / result.wall_time


def legacy_code_rate(rev: str, timesteps: int) -> float:
    """The legacy configuration on the code of git revision ``rev`` (exported, run in a subprocess)."""
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", rev, "agents", "flutter_env"], check=True, capture_output=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        code = (
            "import json, sys, time, torch\n"
            "torch.set_num_threads(1)\n"
            "from stable_baselines3 import PPO\n"
            "from agents.learning.config import load_config\n"
            "from agents.learning.train import make_training_env\n"
            "config = load_config(None)\n"
            f"config.n_envs = {LEGACY['n_envs']}\n"
            f"config.ppo.update(n_steps={LEGACY['n_steps']}, batch_size={LEGACY['batch_size']}, "
            f"n_epochs={LEGACY['n_epochs']})\n"
            f"config.policy_kwargs.update({LEGACY['policy_kwargs']!r})\n"
            "env = make_training_env(config, 0)\n"
            "model = PPO(config.policy_class(), env, policy_kwargs=config.resolved_policy_kwargs(), seed=0,"
            " device='cpu', **config.ppo_kwargs())\n"
            f"model.learn({min(timesteps // 10, 20_000)})\n"
            "t = time.perf_counter()\n"
            f"model.learn({timesteps}, reset_num_timesteps=False)\n"
            f"print(json.dumps({timesteps} / (time.perf_counter() - t)))\n"
        )
        env = {**os.environ, "PYTHONPATH": tmp, "OMP_NUM_THREADS": "1"}
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, cwd=tmp, check=True, capture_output=True, text=True
        ).stdout
    return float(out.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=200_000, help="timed steps per row (default 200000)")
    parser.add_argument("--legacy-rev", default=None, help="git revision of today's code, to time it too")
    parser.add_argument("--json", default=None, help="also write the rows to this JSON file")
    args = parser.parse_args(argv)
    n = args.timesteps
    rows: dict[str, float] = {}
    if args.legacy_rev:
        rows[f"legacy config, code of {args.legacy_rev}"] = legacy_code_rate(args.legacy_rev, n)
    rows["legacy config, current code"] = flutter_rate(LEGACY, n)
    rows["default config"] = flutter_rate(None, n)
    rows["fast scenario"] = flutter_rate(_fast_overrides(), n)
    rows["default config on Pendulum-v1 (make_vec, 32 envs)"] = pendulum_rate(n)
    rows["default config, train() with evaluations"] = train_rate(4 * n)
    base = rows.get(f"legacy config, code of {args.legacy_rev}") or rows["legacy config, current code"]
    print(f"PPO training throughput, {n} timed env steps per row, 1 torch thread (load {os.getloadavg()[0]:.2f})")
    print(f"{'':58} {'steps/s':>9} {'x measured today':>17} {'x 13.4k':>8}")
    for name, rate in rows.items():
        print(f"{name:58} {rate:9.0f} {rate / base:17.2f} {rate / README_RATE:8.2f}")
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {"timesteps": n, "rows": rows, "readme_rate": README_RATE, "loadavg": os.getloadavg()[0]}, indent=2
            )
            + "\n"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
