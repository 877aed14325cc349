"""Hyperparameter search with Optuna (``flutter-env tune``), as rl-baselines3-zoo does it.

A TPE sampler proposes the hyperparameters of a trial (:data:`SEARCH_SPACES`, on top of the
algorithm's config entry); the trial trains a short run whose periodic evaluations on the
matched selection episodes (seeds ``EVAL_SEED + i``) are reported to a median pruner, which
stops trials worse than the median of the earlier ones at the same step. The objective is
the best selection-episode total cost ratio ``sum J / sum J_LQR`` of the trial (lower is
better; the held-out test episodes are never used). The study lives in an Optuna storage
(``sqlite:///tune.db``, or any RDB URL), so several processes or machines can work on one
study at once. The best trial is written as a config file whose entry
``flutter-env train --algo ALGO --config FILE`` reads as it is.

Each trial trains in a temporary folder ``flutter-tune-<pid>-*`` (removed when the trial ends);
folders left by a killed process (its pid gone) are removed when the next tuning starts. An
interrupted tuning (SIGINT) raises :class:`TuneInterrupted`, which says what the storage keeps.
"""

from __future__ import annotations

import contextlib
import copy
import logging
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.learning.config import TrainConfig, load_config
from agents.storage import write_text
from flutter_env.errors import InvalidParameterError, require

__all__ = ["SEARCH_SPACES", "TuneInterrupted", "TuneResult", "apply_params", "remove_stale_work_dirs", "tune"]

#: The temporary trial folders: ``flutter-tune-<pid>-<random>``.
WORK_PREFIX = "flutter-tune-"


def _ppo(trial: Any) -> dict[str, Any]:
    return {
        "learning_rate": f"lin_{trial.suggest_float('learning_rate', 5e-5, 2e-3, log=True):.3g}",
        "n_steps": trial.suggest_categorical("n_steps", [32, 64, 128, 256]),
        "batch_size": trial.suggest_categorical("batch_size", [512, 1024, 2048, 4096]),
        "n_epochs": trial.suggest_categorical("n_epochs", [3, 5, 10]),
        "gamma": trial.suggest_categorical("gamma", [0.98, 0.99, 0.995]),
        "gae_lambda": trial.suggest_categorical("gae_lambda", [0.9, 0.95, 0.98]),
        "ent_coef": trial.suggest_float("ent_coef", 1e-4, 5e-2, log=True),
        "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3]),
        "policy_kwargs.log_std_init": trial.suggest_float("log_std_init", -4.0, -1.5),
    }


def _off_policy(trial: Any) -> dict[str, Any]:
    """The search space SAC and TD3 share (drawn first, in this order)."""
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [256, 512, 1024]),
        "gamma": trial.suggest_categorical("gamma", [0.98, 0.99, 0.995]),
        "tau": trial.suggest_categorical("tau", [0.005, 0.01, 0.02]),
        "n_steps": trial.suggest_categorical("n_steps", [1, 5, 10, 20]),
    }


def _sac(trial: Any) -> dict[str, Any]:
    return {
        **_off_policy(trial),
        "target_entropy": trial.suggest_float("target_entropy", -20.0, -4.0),
        "policy_kwargs.action_scale": trial.suggest_categorical("action_scale", [1.0, 10.0, 30.0]),
    }


def _td3(trial: Any) -> dict[str, Any]:
    return {
        **_off_policy(trial),
        "noise_std": trial.suggest_float("noise_std", 0.003, 0.05, log=True),
        "target_policy_noise": trial.suggest_float("target_policy_noise", 0.003, 0.05, log=True),
        "policy_kwargs.action_scale": trial.suggest_categorical("action_scale", [1.0, 10.0, 30.0]),
    }


def _ppo_lstm(trial: Any) -> dict[str, Any]:
    out = _ppo(trial)
    out["policy_kwargs.lstm_hidden_size"] = trial.suggest_categorical("lstm_hidden_size", [32, 64, 128])
    return out


def _ars(trial: Any) -> dict[str, Any]:
    return {
        "learning_rate": trial.suggest_float("learning_rate", 0.01, 0.1, log=True),
        "delta_std": trial.suggest_float("delta_std", 0.005, 0.05, log=True),
        "step_decay": trial.suggest_float("step_decay", 0.001, 0.05, log=True),
        "averaging": trial.suggest_categorical("averaging", [0.0, 0.8, 0.9, 0.95]),
    }


#: The search space of each algorithm: a trial -> ``{key: value}``, ``policy_kwargs.<name>`` for a policy keyword.
SEARCH_SPACES: dict[str, Callable[[Any], dict[str, Any]]] = {
    "ppo": _ppo,
    "sac": _sac,
    "td3": _td3,
    "ppo_lstm": _ppo_lstm,
    "ars": _ars,
}


def apply_params(config: TrainConfig, params: Mapping[str, Any]) -> TrainConfig:
    """``config`` with ``params`` set (``policy_kwargs.<name>`` into the policy keywords), validated again."""
    data = config.to_dict()
    for key, value in params.items():
        if key.startswith("policy_kwargs."):
            data["policy_kwargs"] = {**dict(data.get("policy_kwargs") or {}), key.split(".", 1)[1]: value}
        elif key == "noise_std":
            data["noise_std"] = value
            data.setdefault("noise_type", "normal")
            if data.get("noise_type") is None:
                data["noise_type"] = "normal"
        else:
            data[key] = value
    return TrainConfig.from_dict(data, trust_config=config.trust_config)


@dataclass(frozen=True)
class TuneResult:
    """The study after this process's trials: its name, the best trial, and the config file written."""

    study_name: str
    n_trials: int
    best_value: float | None
    best_params: dict[str, Any]
    config_file: Path | None


class TuneInterrupted(KeyboardInterrupt):
    """Tuning stopped by ``KeyboardInterrupt`` (SIGINT); the message says what the storage keeps and how to go on."""


class _QuietInterrupt(logging.Filter):
    """Drops Optuna's report of a trial stopped by ``KeyboardInterrupt`` (a traceback, then "failed with value
    None"): :class:`TuneInterrupted` says it in one line."""

    def __init__(self) -> None:
        super().__init__()
        self.dropping = False

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and isinstance(record.exc_info[1], KeyboardInterrupt):
            self.dropping = True
            return False
        if self.dropping and "failed with value" in record.getMessage():
            self.dropping = False
            return False
        return True


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)  # signal 0: only asks whether the process exists (POSIX)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale_work_dirs(parent: str | Path | None = None) -> list[Path]:
    """Remove the trial folders ``flutter-tune-<pid>-*`` in ``parent`` (default: the temporary folder) whose
    process is gone (killed, say, before it could clean up); returns them. POSIX only (elsewhere: none)."""
    if os.name != "posix":
        return []
    removed = []
    for path in Path(parent if parent is not None else tempfile.gettempdir()).glob(WORK_PREFIX + "*"):
        m = re.fullmatch(re.escape(WORK_PREFIX) + r"(\d+)-\w+", path.name)
        if m is None or not path.is_dir() or int(m.group(1)) == os.getpid() or _alive(int(m.group(1))):
            continue
        with contextlib.suppress(OSError):
            if path.stat().st_uid == os.getuid():
                shutil.rmtree(path)
                removed.append(path)
    return removed


def _check_storage(storage: str) -> None:
    """A SQLite storage's folder must exist (SQLAlchemy would say only "unable to open database file")."""
    if storage.startswith("sqlite:///"):
        file = storage[len("sqlite:///") :]
        if file and file != ":memory:" and not Path(file).parent.is_dir():
            raise InvalidParameterError(
                f"--storage {storage!r}: the folder {Path(file).parent} does not exist; create it or give another path"
            )


def _create_study(optuna: Any, storage: str | None, **kwargs: Any) -> Any:
    """``optuna.create_study``; a storage URL that cannot be opened is one ``InvalidParameterError``."""
    if storage is not None:
        _check_storage(storage)
    try:
        return optuna.create_study(storage=storage, **kwargs)
    except Exception as exc:  # SQLAlchemy's errors (a bad URL, a database that cannot be opened), a missing driver
        if not (isinstance(exc, (ImportError, ValueError)) or type(exc).__module__.startswith("sqlalchemy")):
            raise
        detail = " ".join(str(exc).split("(Background on this error")[0].split())
        raise InvalidParameterError(
            f"--storage {storage!r} is not a usable Optuna storage ({detail}); give an RDB "
            "URL such as sqlite:///tune.db"
        ) from None


def _entry(config: TrainConfig) -> dict[str, Any]:
    """A config entry (rl-zoo format) of ``config``: what ``load_config`` reads back."""
    data = config.to_dict()
    for key in ("algo", "env_id", "scenario", "env_kwargs"):
        data.pop(key, None)
    if data.get("normalize") is None:
        data["normalize"] = False
    return data


def tune(
    algo: str,
    *,
    trials: int,
    storage: str | None = None,
    study_name: str | None = None,
    config_file: str | Path | None = None,
    scenario: str | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    timesteps: int | None = None,
    n_evaluations: int = 10,
    eval_episodes: int = 20,
    seed: int = 0,
    sampler_seed: int | None = None,
    n_startup_trials: int = 5,
    out: str | Path | None = None,
    work_dir: str | Path | None = None,
    log: Callable[[str], None] = print,
    trust_config: bool = False,
) -> TuneResult:
    """Run ``trials`` Optuna trials of ``algo`` in the study ``study_name`` of ``storage`` and write the best.

    Parameters
    ----------
    trials:
        Trials this process runs (other processes may add theirs to the same study).
    storage:
        Optuna storage URL (``sqlite:///tune.db``); ``None`` keeps the study in memory.
    study_name:
        Default ``"<algo>-<env>[-<scenario>]"``.
    timesteps:
        Training timesteps per trial (default: the config's ``n_timesteps``).
    n_evaluations:
        Evaluations per trial, reported to the median pruner (which waits for a third of them).
    eval_episodes:
        Matched selection episodes per evaluation.
    seed:
        Training seed of every trial (the sampler is seeded with ``sampler_seed``; leave it ``None``
        when several processes share a study, or they would propose the same first trials).
    out:
        Where the best trial's config goes (default ``tuned-<algo>.yml``).
    trust_config:
        As in :func:`~agents.learning.config.load_config`: the config may name classes outside the allow-list.

    Raises
    ------
    TuneInterrupted
        On ``KeyboardInterrupt``: the finished trials stay in ``storage`` (and the best so far is
        written to ``out``); the message says how to continue, or that an in-memory study is lost.
    """
    require("optuna", "train")
    import optuna

    from agents.learning.train import check_env_kwargs, train

    if trials < 1:
        raise InvalidParameterError(f"trials must be >= 1, got {trials}")
    if n_evaluations < 1:
        raise InvalidParameterError(f"n_evaluations must be >= 1, got {n_evaluations}")
    base = load_config(config_file, scenario=scenario, algo=algo, trust_config=trust_config)
    base.env_kwargs.update(dict(env_kwargs or {}))
    check_env_kwargs(base.env_kwargs)
    total = int(timesteps) if timesteps is not None else base.n_timesteps
    eval_freq = max(total // n_evaluations, 1)
    name = study_name or f"{algo}-{base.env_id}" + (f"-{scenario}" if scenario else "")
    sampler = optuna.samplers.TPESampler(n_startup_trials=n_startup_trials, seed=sampler_seed, multivariate=True)
    pruner = optuna.pruners.MedianPruner(n_startup_trials=n_startup_trials, n_warmup_steps=n_evaluations // 3)
    study = _create_study(
        optuna, storage, study_name=name, load_if_exists=True, direction="minimize", sampler=sampler, pruner=pruner
    )
    if work_dir is None:
        remove_stale_work_dirs()
    work = Path(work_dir) if work_dir is not None else Path(tempfile.mkdtemp(prefix=f"{WORK_PREFIX}{os.getpid()}-"))
    space = SEARCH_SPACES[algo]

    def objective(trial: Any) -> float:
        params = space(trial)
        try:
            config = apply_params(base, params)
        except ValueError as exc:  # a combination the algorithm rejects
            raise optuna.TrialPruned(f"invalid combination: {exc}") from None
        run_dir = work / f"trial-{trial.number}"
        step = [0]

        def report(entry: Mapping[str, Any]) -> None:
            step[0] += 1
            trial.report(float(entry["eval_total_cost_ratio"]), step[0])
            if trial.should_prune():
                log(
                    f"trial {trial.number}: pruned at evaluation {step[0]} (ratio {entry['eval_total_cost_ratio']:.4f})"
                )
                raise optuna.TrialPruned()

        try:
            result = train(
                config,
                run_dir,
                seed=seed,
                timesteps=total,
                eval_episodes=eval_episodes,
                eval_freq=eval_freq,
                checkpoint_freq=0,
                test_episodes=0,
                progress_bar=False,
                on_evaluation=report,
            )
        finally:
            shutil.rmtree(run_dir, ignore_errors=True)
        best = min((e["eval_total_cost_ratio"] for e in result.curve), default=float("inf"))
        log(f"trial {trial.number}: best selection ratio {best:.4f} ({result.wall_time:.0f} s) {params}")
        return best

    path = Path(out) if out is not None else Path(f"tuned-{algo}.yml")
    quiet, optimize_log = _QuietInterrupt(), logging.getLogger("optuna.study._optimize")
    optimize_log.addFilter(quiet)
    try:
        study.optimize(objective, n_trials=trials, catch=(ValueError,))
    except KeyboardInterrupt:
        raise TuneInterrupted(_interrupted(optuna, study, storage, name, base, space, path, scenario)) from None
    finally:
        optimize_log.removeFilter(quiet)
        if work_dir is None:
            shutil.rmtree(work, ignore_errors=True)
    completed = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not completed:
        return TuneResult(name, len(study.trials), None, {}, None)
    best = study.best_trial
    best_config = apply_params(base, _params_of(best, space))
    _write_config(path, best_config, best, name, scenario)
    return TuneResult(name, len(study.trials), float(best.value), dict(best.params), path)


def _interrupted(
    optuna: Any,
    study: Any,
    storage: str | None,
    name: str,
    base: TrainConfig,
    space: Callable[[Any], dict[str, Any]],
    path: Path,
    scenario: str | None,
) -> str:
    """What an interrupted tuning kept (the best trial so far written to ``path``), as one line."""
    completed = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    best = ""
    if completed:
        trial = study.best_trial
        _write_config(path, apply_params(base, _params_of(trial, space)), trial, name, scenario)
        best = f"; the best so far (trial {trial.number}, {trial.value:.4f}) is written to {path}"
    if storage is None:
        return (
            f"tuning interrupted: the study {name!r} was in memory, its {len(completed)} finished trial(s) are "
            f"not kept{best}; give --storage sqlite:///tune.db to keep trials across runs"
        )
    return (
        f"tuning interrupted: the study {name!r} keeps its {len(completed)} finished trial(s) in {storage} (the "
        f"interrupted one is recorded as failed){best}; continue it with the same command (--storage {storage} "
        f"--study-name {name})"
    )


def _params_of(trial: Any, space: Callable[[Any], dict[str, Any]]) -> dict[str, Any]:
    """The config values of a finished trial (replaying its suggestions through the search space)."""
    import optuna

    return space(optuna.trial.FixedTrial(trial.params))


def _write_config(path: Path, config: TrainConfig, trial: Any, study: str, scenario: str | None) -> None:
    import yaml

    entries: dict[str, Any] = {config.env_id: _entry(config)}
    if config.env_kwargs:
        entries[f"{config.env_id}/tuned"] = {"env_kwargs": copy.deepcopy(config.env_kwargs)}
    header = (
        f"# Best trial {trial.number} of the Optuna study {study!r}: selection-episode sum J / sum J_LQR = "
        f"{trial.value:.4f}\n# params: {dict(trial.params)}\n"
        f"# Train it: flutter-env train --algo {config.algo} --config {path}"
        + (" --scenario tuned" if config.env_kwargs else "")
        + "\n"
    )
    write_text(path, header + yaml.safe_dump(entries, sort_keys=False))
