"""The benchmark's controllers: built per scenario from the nominal model, or loaded from a trained run.

:func:`classical` designs one of :data:`agents.benchmark.config.CLASSICAL` on the scenario's
nominal model (never the drawn wing); a design that does not apply (LQR without the state,
say) is reported as not applicable with its reason. :class:`TorqueLaw` keeps a learned
policy's torques under another torque limit. :func:`trained_run` trains a learned
controller on a track, or reuses a complete run folder of the same configuration and seed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.config import BenchmarkSet, Scenario, Track
from flutter_env.errors import ControlDesignError, InvalidParameterError, MissingDependencyError
from flutter_env.plant.config import EnvConfig

__all__ = ["NotApplicable", "TorqueLaw", "classical", "learned", "trained_run"]


class NotApplicable(Exception):
    """A controller that cannot be designed for a track (the message says why)."""


def classical(name: str, track: Track, sc: Scenario, bset: BenchmarkSet) -> Any:
    """Design controller ``name`` for scenario ``sc`` of ``track`` on the nominal model (at
    :meth:`~agents.benchmark.config.Track.design_speed`: a test-split scenario's nearest training speed)."""
    from agents.controllers import LQRController, OpenLoop

    cfg = EnvConfig(**track.env_kwargs(sc))
    u = track.design_speed(sc)  # a test-split scenario's design is made at the nearest training speed
    try:
        if name == "open_loop":
            return OpenLoop(cfg.n_act)
        if name == "lqr_fixed":
            return LQRController.from_env(cfg, flow_speed=bset.design_factor(track) * track.flutter_speed)
        if name == "lqr":
            return LQRController.from_env(cfg, flow_speed=u)
        if name == "lqg":
            from agents.controllers.lqg import LQGController

            return LQGController.from_env(cfg, flow_speed=u)
        if name == "lqg_transient":
            from agents.controllers.lqg import LQGController

            return LQGController.from_env(cfg, flow_speed=u, transient=True)
        if name == "mpc":
            from agents.controllers.mpc import MPCController

            return MPCController.from_env(cfg, horizon=bset.mpc_horizon, flow_speed=u)
        if name == "hinf":
            from agents.controllers.hinf import HinfController

            return HinfController.from_env(cfg, flow_speed=u)
    except (ControlDesignError, InvalidParameterError, MissingDependencyError, ImportError) as exc:
        raise NotApplicable(str(exc)) from None
    raise InvalidParameterError(f"unknown classical controller {name!r}")


class TorqueLaw:
    """A learned policy's own torque law under another torque limit.

    The policy was trained with ``trained_max_torque``: its torque is ``action * trained_max_torque``;
    the scenario's actuators apply at most ``max_torque``, so the normalized action becomes
    ``clip(torque / max_torque, -1, 1)``.
    """

    def __init__(self, policy: Any, trained_max_torque: np.ndarray, max_torque: np.ndarray) -> None:
        self.policy = policy
        self.scale = np.asarray(trained_max_torque, dtype=float) / np.asarray(max_torque, dtype=float)

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        action, state = self.policy.predict(observation, state, episode_start, deterministic)
        return np.clip(np.asarray(action) * self.scale, -1.0, 1.0).astype(np.float32), state

    def reset(self) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset()


def learned(run_dir: str | Path, track: Track, sc: Scenario) -> Any:
    """The learned policy of ``run_dir`` for scenario ``sc`` (its torque law kept under the scenario's limit)."""
    from agents.learning.policy_io import load_policy

    policy = load_policy(run_dir)
    cfg = EnvConfig(**track.env_kwargs(sc))
    trained = policy.env_config
    if trained.obs_dim != cfg.obs_dim or trained.n_act != cfg.n_act:
        raise InvalidParameterError(
            f"the run {run_dir} observes {trained.obs_dim} channels and drives "
            f"{trained.n_act} actuators; track {track.name} needs {cfg.obs_dim} and "
            f"{cfg.n_act}"
        )
    if np.array_equal(trained.max_torque, cfg.max_torque):
        return policy
    return TorqueLaw(policy, trained.max_torque, cfg.max_torque)


def run_folder(out: Path, track: Track, algo: str, seed: int) -> Path:
    return out / "runs" / f"{track.name}-{algo}-seed{seed}"


def trained_run(task: dict[str, Any]) -> dict[str, Any]:
    """Train (or reuse) the run of one ``(track, algorithm, seed)``: a worker task.

    ``task`` holds ``out``, ``track`` (its keywords), ``algo``, ``seed`` and ``learning`` (the set's
    training budget). A complete run folder whose resolved env keywords, algorithm, seed and
    timesteps match is reused; an incomplete or different one is retrained (its folder replaced).
    """
    from agents.learning.train import train_run

    seed, algo = int(task["seed"]), str(task["algo"])
    run_dir = Path(task["run_dir"])
    spec = dict(task["learning"])
    wanted = {
        "algo": algo,
        "seed": seed,
        "env_kwargs": task["env_kwargs"],
        "timesteps": spec.get("timesteps"),
        "config": spec.get("config"),
        "scenario": spec.get("scenario"),
    }
    marker = run_dir / "benchmark.json"
    from agents.learning.policy_io import damaged_files
    from agents.storage import is_complete, write_json

    trust = bool(spec.get("trust_config"))
    if (
        is_complete(run_dir)
        and marker.is_file()
        and json.loads(marker.read_text()) == json.loads(json.dumps(wanted))
        and not damaged_files(run_dir)
    ):  # a damaged run (a truncated zip) is trained again
        return {"run_dir": str(run_dir), "reused": True, **wanted}
    callbacks = []
    if task.get("progress_file"):  # the steps done, for the benchmark's progress lines
        from agents.benchmark.progress import step_reporter
        from agents.learning.config import load_config

        budget = (
            spec.get("timesteps")
            or load_config(spec.get("config"), scenario=spec.get("scenario"), algo=algo, trust_config=trust).n_timesteps
        )
        callbacks.append(step_reporter(task["progress_file"], int(budget)))
    result = train_run(
        algo,
        run_dir,
        env_kwargs=task["env_kwargs"],
        seed=seed,
        timesteps=spec.get("timesteps"),
        config=spec.get("config"),
        scenario=spec.get("scenario"),
        replace=True,
        callbacks=callbacks,
        trust_config=trust,
        test_episodes=0,
    )  # the benchmark scores it on its own held-out episodes
    write_json(marker, wanted)
    return {"run_dir": str(run_dir), "reused": False, "train_seconds": result.get("train_seconds"), **wanted}
