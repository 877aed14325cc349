"""SB3's SAC and SBX's SAC (JAX) on the same env and hyperparameters, in one run: env-steps per second.

SBX is not a dependency of flutter-env; run this from a separate venv that has it and sees the
project's packages, e.g.::

    python3.11 -m venv /tmp/sbxvenv
    echo /path/to/.venv/lib/python3.11/site-packages > /tmp/sbxvenv/lib/python3.11/site-packages/zz_main.pth
    /tmp/sbxvenv/bin/pip install "sbx-rl==0.28.*" "jax<0.12"
    OMP_NUM_THREADS=1 /tmp/sbxvenv/bin/python scripts/bench_sbx.py 20000

Both fly 32 native sub-environments (300-step episodes), an MLP policy of 64 x 64 for actor and
critics, 4 gradient steps of batch 256 per step of the 32 envs; each first learns 2000 steps
(SBX compiles its updates then), and the timed part is the next ``steps`` env-steps. The return
printed is that of the last episodes, not a comparison of quality at so few steps.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import torch
from stable_baselines3 import SAC as SB3SAC
from stable_baselines3.common.vec_env import VecMonitor

from agents.learning.vec_env import NativeVecEnv
from flutter_env.vector_env import TwoPlateWingVectorEnv

HYPER = {
    "learning_starts": 256,
    "buffer_size": 20000,
    "batch_size": 256,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "tau": 0.005,
    "train_freq": 1,
    "gradient_steps": 4,
    "ent_coef": "auto",
    "policy_kwargs": {"net_arch": [64, 64]},
    "seed": 0,
    "verbose": 0,
}


def main() -> None:
    from sbx import SAC as SBXSAC

    torch.set_num_threads(1)
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 20000
    for name, cls in (("sbx", SBXSAC), ("sb3", SB3SAC)):
        env = VecMonitor(NativeVecEnv(TwoPlateWingVectorEnv(32, max_episode_steps=300)))
        model = cls("MlpPolicy", env, **HYPER)
        model.learn(2000)
        t0 = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        seconds = time.perf_counter() - t0
        returns = [ep["r"] for ep in model.ep_info_buffer]
        print(
            f"{name}: {steps} env-steps in {seconds:.1f} s = {steps / seconds:.0f} env-steps/s, "
            f"{steps // 32 * 4} gradient steps; mean return of the last {len(returns)} episodes "
            f"{np.mean(returns):.3f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
