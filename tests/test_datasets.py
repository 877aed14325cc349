"""Expert trajectories as a Minari dataset: written by `flutter-env dataset`'s function, read back with Minari's API."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("minari")
pytest.importorskip("h5py")  # Minari's storage backend (minari[hdf5])


@pytest.mark.slow
def test_the_dataset_round_trip_keeps_the_episodes_and_the_reference_scores(tmp_path: Path) -> None:
    import minari

    from agents.controllers import OpenLoop
    from agents.learning.datasets import load_dataset, record_episodes, write_dataset
    from agents.learning.distill import make_expert

    env = {"observation": "sensors", "obs_noise": 0.01}
    summary = write_dataset(tmp_path, env, expert="lqg", episodes=3, seed=7, name="flutter/test-lqg-v0")
    data = load_dataset(tmp_path, "flutter/test-lqg-v0")
    assert data.total_episodes == 3 and data.total_steps == summary["steps"] == 3000
    expert = record_episodes(make_expert("lqg", env), env, 3, seed=7)
    for ep, mine in zip(data.iterate_episodes(), expert, strict=True):
        np.testing.assert_array_equal(ep.observations, mine["observations"])
        np.testing.assert_array_equal(ep.actions, mine["actions"])
        np.testing.assert_allclose(ep.rewards, mine["rewards"])
        np.testing.assert_array_equal(ep.infos["state"], mine["states"])
    # the normalized score: 0 for the open loop's mean return, 1 for the expert's
    zero = np.mean([e["rewards"].sum() for e in record_episodes(OpenLoop(4), env, 3, seed=7)])
    best = np.mean([e["rewards"].sum() for e in expert])
    np.testing.assert_allclose(minari.get_normalized_score(data, np.array([zero, best])), [0.0, 1.0], atol=1e-9)
    with pytest.raises(ValueError, match="exists"):
        write_dataset(tmp_path, env, expert="lqg", episodes=1, name="flutter/test-lqg-v0")


@pytest.mark.slow
def test_the_command_names_the_tracks(tmp_path: Path) -> None:
    from agents.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["dataset", "--track", "windy", "--out", str(tmp_path)])
    assert exc.value.code == 2
