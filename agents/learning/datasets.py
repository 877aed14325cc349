"""Expert trajectories as Minari datasets (``flutter-env dataset``), for offline RL and behaviour cloning.

:func:`write_dataset` flies ``episodes`` seeded episodes of a benchmark track's training
distribution (``configs/benchmark.yml``: the track's plant over its speed range, the speed
observed; or any ``env_kwargs``) with an expert of :data:`agents.learning.distill.EXPERTS`,
all at once in the native vector env, and stores them as a local Minari dataset (no remote:
``MINARI_DATASETS_PATH`` is the output folder). Each step holds the env's observation, the
expert's action, the reward, the termination and truncation flags, and in ``infos`` the true
state (``state``, privileged information for training code only).

The reference scores are the open loop's and the expert's mean returns on the same seeded
episodes (``ref_min_score``, ``ref_max_score``), so that ``minari.get_normalized_score``
reads as a fraction of the way from the open loop to the expert (1: as good as the expert).
Load it back with Minari's own API::

    import os, minari
    os.environ["MINARI_DATASETS_PATH"] = DIR
    data = minari.load_dataset("flutter/sensors-lqg-v0")
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from flutter_env.errors import InvalidParameterError, require

__all__ = ["DATASET_SEED", "add_command", "dataset_id", "load_dataset", "record_episodes", "write_dataset"]

#: Dataset episodes are seeded ``DATASET_SEED + i`` (disjoint from the evaluation and test seeds).
DATASET_SEED = 4_000_000_000


def dataset_id(track: str, expert: str, version: int = 0) -> str:
    """Minari's ``namespace/name-v<version>``: ``flutter/<track>-<expert>-v0``."""
    return f"flutter/{track}-{expert}-v{int(version)}"


def record_episodes(
    controller: Any, env_kwargs: Mapping[str, Any], episodes: int, seed: int = DATASET_SEED
) -> list[dict[str, Any]]:
    """Fly ``controller`` on ``episodes`` episodes (seeds ``seed + i``) at once; one dict of arrays per episode
    (``observations`` T+1, ``actions``/``rewards``/``terminations``/``truncations`` T, ``states`` T+1, ``seed``)."""
    from flutter_env.vector_env import TwoPlateWingVectorEnv

    env = TwoPlateWingVectorEnv(int(episodes), **dict(env_kwargs))
    N, T = env.num_envs, env.max_episode_steps
    obs, info = env.reset(seed=[int(seed) + i for i in range(N)])
    reset = getattr(controller, "reset", None)
    if callable(reset):
        reset()
    rec: dict[str, list[np.ndarray]] = {
        "obs": [obs.copy()],
        "state": [info["state"].copy()],
        "act": [],
        "rew": [],
        "term": [],
        "trunc": [],
    }
    alive, start = np.ones(N, dtype=bool), np.ones(N, dtype=bool)
    steps = np.zeros(N, dtype=np.int64)
    for _ in range(T):
        action, _ = controller.predict(obs, episode_start=start, deterministic=True)
        action = np.asarray(action, dtype=np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        for key, value in (
            ("obs", obs),
            ("state", info["state"]),
            ("act", action),
            ("rew", reward),
            ("term", terminated),
            ("trunc", truncated),
        ):
            rec[key].append(np.array(value))
        steps[alive] += 1
        start = np.zeros(N, dtype=bool)
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    env.close()
    out = []
    for i in range(N):
        n = int(steps[i])
        out.append(
            {
                "seed": int(seed) + i,
                "observations": np.stack([o[i] for o in rec["obs"][: n + 1]]),
                "states": np.stack([s[i] for s in rec["state"][: n + 1]]),
                "actions": np.stack([a[i] for a in rec["act"][:n]]),
                "rewards": np.array([r[i] for r in rec["rew"][:n]], dtype=np.float64),
                "terminations": np.array([t[i] for t in rec["term"][:n]], dtype=bool),
                "truncations": np.array([t[i] for t in rec["trunc"][:n]], dtype=bool),
            }
        )
    return out


def write_dataset(
    out: str | Path,
    env_kwargs: Mapping[str, Any],
    *,
    expert: str = "lqg",
    episodes: int = 100,
    track: str | None = None,
    seed: int = DATASET_SEED,
    name: str | None = None,
) -> dict[str, Any]:
    """Write the expert's episodes of the env ``env_kwargs`` as the Minari dataset ``flutter/<track>-<expert>-v0``
    (``track`` only names it; default ``env``) under ``out``. Returns a summary (the id, the folder, the episode
    and step counts, both reference scores)."""
    require("minari", "train")
    require("h5py", "train")  # Minari's storage (minari[hdf5])
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    import flutter_env  # noqa: F401  (registers TwoPlateWing-v0)
    from agents.controllers import OpenLoop
    from agents.learning.distill import make_expert
    from flutter_env.plant.config import EnvConfig

    if int(episodes) < 1:
        raise InvalidParameterError(f"episodes must be >= 1, got {episodes}")
    kwargs = dict(env_kwargs)
    config = EnvConfig(**kwargs)
    controller = make_expert(expert, config)
    data = record_episodes(controller, kwargs, int(episodes), seed)
    zero = record_episodes(OpenLoop(config.n_act), kwargs, int(episodes), seed)
    ref_max = float(np.mean([e["rewards"].sum() for e in data]))
    ref_min = float(np.mean([e["rewards"].sum() for e in zero]))
    buffers = [
        EpisodeBuffer(
            id=k,
            seed=e["seed"],
            observations=list(e["observations"]),
            actions=list(e["actions"]),
            rewards=list(e["rewards"]),
            terminations=list(e["terminations"]),
            truncations=list(e["truncations"]),
            infos={"state": list(e["states"])},
        )
        for k, e in enumerate(data)
    ]
    folder = Path(out)
    ident = name or dataset_id(track or "env", expert)
    target = folder / ident.split("/")[0] / ident.split("/", 1)[-1]
    if target.exists():
        raise InvalidParameterError(f"{target} exists (dataset {ident}); choose another --out or remove it")
    folder.mkdir(parents=True, exist_ok=True)
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(folder.resolve())
    try:
        env = gym.make("TwoPlateWing-v0", **kwargs)
        minari.create_dataset_from_buffers(
            dataset_id=ident,
            buffer=buffers,
            env=env,
            algorithm_name=f"flutter-env expert {expert}",
            ref_min_score=ref_min,
            ref_max_score=ref_max,
            author="flutter-env",
            description=(
                f"{len(buffers)} episodes of the {expert} expert on {track or 'the given env'} "
                f"(seeds {seed}..{seed + len(buffers) - 1}); ref_min_score: the open loop's mean return, "
                f"ref_max_score: the expert's, on the same episodes; infos['state']: the true state"
            ),
        )
        env.close()
    except BaseException:
        import shutil

        shutil.rmtree(target, ignore_errors=True)  # no half-written dataset
        raise
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous
    return {
        "dataset_id": ident,
        "path": str(folder),
        "episodes": len(buffers),
        "steps": int(sum(len(e["actions"]) for e in data)),
        "ref_min_score": ref_min,
        "ref_max_score": ref_max,
        "env_kwargs": kwargs,
    }


def load_dataset(path: str | Path, ident: str) -> Any:
    """``minari.load_dataset(ident)`` from the local folder ``path`` (no download)."""
    require("minari", "train")
    import minari

    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(path).resolve())
    try:
        return minari.load_dataset(ident, download=False)
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def add_command(sub: Any, track_env: Any) -> None:
    """``flutter-env dataset``: an expert's episodes of a benchmark track as a local Minari dataset
    (``track_env(name)``: the track's training env keywords, from the benchmark layer above this one)."""
    from agents.learning.distill import EXPERTS

    p = sub.add_parser(
        "dataset",
        help="an expert's episodes of a track as a Minari dataset (offline RL, cloning)",
        description="Flies an expert (LQG, H-infinity, MPC, ...) on seeded episodes of a benchmark "
        "track's training env and writes them as a local Minari dataset, with the open "
        "loop's and the expert's mean returns as its reference scores.",
    )
    p.add_argument("--track", default="sensors", help="benchmark track of the quick set (default sensors)")
    p.add_argument("--expert", default="lqg", choices=sorted(EXPERTS), help="the controller (default lqg)")
    p.add_argument("--episodes", type=int, default=100, help="number of episodes (default 100)")
    p.add_argument("--seed", type=int, default=DATASET_SEED, help=f"first episode seed (default {DATASET_SEED})")
    p.add_argument("--out", required=True, help="folder of the dataset (MINARI_DATASETS_PATH when loading)")
    p.set_defaults(run=lambda args: _cmd_dataset(args, track_env))


def _cmd_dataset(args: Any, track_env: Any) -> int:
    import json

    summary = write_dataset(
        args.out, track_env(args.track), expert=args.expert, episodes=args.episodes, track=args.track, seed=args.seed
    )
    print(json.dumps({k: v for k, v in summary.items() if k != "env_kwargs"}, indent=2))
    return 0
