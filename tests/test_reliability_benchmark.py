"""The benchmark's defects of issue 30, each reproduced: progress, failed and missing cells, damaged stores,
the resume hint, two processes on one folder, relative config paths, killed writers' temporaries, provenance."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import flutter_env
from agents.benchmark import load_benchmark, run_benchmark
from agents.benchmark.commands import INCOMPLETE, resume_command
from agents.benchmark.progress import Progress
from agents.benchmark.report import build_summary, expected_keys, write_reports
from agents.benchmark.run import cell_keys
from agents.benchmark.store import ResultsStore
from agents.cli import build_parser, main
from agents.storage import FolderLockedError, exclusive_lock, remove_stale_partials, replacing

TINY = """
tracks:
  ideal: {env: {}}
sets:
  t:
    tracks: [ideal]
    controllers: [open_loop, lqr]
    episodes: 3
    grid: {speed_factors: [1.5, 4.0], max_torques: [0.2], init_scales: [0.05]}
"""
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def complete(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    """A complete store of the tiny set (4 cells) and the run's log lines."""
    base = tmp_path_factory.mktemp("bench")
    (base / "tiny.yml").write_text(TINY)
    lines: list[str] = []
    run_benchmark(load_benchmark(base / "tiny.yml", "t"), base / "out", log=lines.append, progress_every=0)
    return base / "out", lines


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(".lock"))
    return dst


def _delete(folder: Path, controller: str, factor: float | None = None) -> None:
    with sqlite3.connect(folder / ResultsStore.FILE) as db:
        if factor is None:
            db.execute("DELETE FROM cells WHERE controller = ?", (controller,))
        else:
            db.execute("DELETE FROM cells WHERE controller = ? AND scenario LIKE ?", (controller, f"u={factor:g}u_f%"))


# --- 1. progress --------------------------------------------------------------------------------------
def test_progress_lines_are_throttled_and_estimate_the_remaining_time() -> None:
    now = [0.0]
    lines: list[str] = []
    p = Progress("cells", 20, log=lines.append, every=5.0, clock=lambda: now[0])
    for i in range(1, 21):
        now[0] = float(i)  # one cell a second
        p.update(i, force=i == 20)
    assert len(lines) == 5  # at 1, 6, 11, 16 s and the last: not one per cell
    assert lines[0] == "cells 1/20 (5%) | elapsed 1 s | remaining ~19 s"
    assert lines[1] == "cells 6/20 (30%) | elapsed 6 s | remaining ~14 s"
    assert lines[-1] == "cells 20/20 (100%) | elapsed 20 s | done"
    steps = Progress("training", 2_000_000, unit="steps", log=lines.append, every=0, clock=lambda: now[0])
    now[0] = 80.0
    steps.drop(1_000_000)  # a reused run's budget
    steps.update(250_000, "0 of 1 runs finished")
    assert lines[-1] == (
        "training 250.0k/1.00M steps (25%) | 0 of 1 runs finished | elapsed 1 min 00 s | remaining ~3 min 00 s"
    )


@pytest.mark.slow
def test_the_cells_phase_reports_progress(complete: tuple[Path, list[str]]) -> None:
    _, lines = complete
    progress = [x for x in lines if x.startswith("cells ")]
    assert [x.split(" |")[0] for x in progress] == [
        "cells 1/4 (25%)",
        "cells 2/4 (50%)",
        "cells 3/4 (75%)",
        "cells 4/4 (100%)",
    ]
    assert "remaining ~" in progress[0] and progress[-1].endswith("| done")


@pytest.mark.slow
def test_training_progress_a_damaged_run_retrained_and_a_failed_cell_gives_exit_status_3(tmp_path: Path) -> None:
    """A truncated best_model.zip of a complete run is trained again; a model that is a readable zip but
    no policy makes its cells fail: the exit status says so, the report lists them."""
    config = tmp_path / "b.yml"
    config.write_text("""
tracks:
  ideal: {env: {}}
sets:
  t:
    tracks: [ideal]
    controllers: [open_loop, ppo]
    episodes: 2
    grid: {speed_factors: [2.0], max_torques: [0.2], init_scales: [0.05]}
    learning: {ppo: {scenario: smoke, timesteps: 512}}
""")
    out = tmp_path / "out"
    lines: list[str] = []
    run_benchmark(load_benchmark(config, "t"), out, log=lines.append, progress_every=0)
    assert any(
        re.match(r"training 512/512 steps \(100%\) \| 1 of 1 runs finished \| elapsed .* \| done", x) for x in lines
    ), lines
    command = [sys.executable, "-m", "agents", "benchmark", "--config", str(config), "--set", "t", "--out", str(out)]
    best = out / "runs" / "ideal-ppo-seed0" / "best_model.zip"
    best.write_bytes(best.read_bytes()[:100])  # truncated: the complete run is not reused but trained again
    (out / ResultsStore.FILE).unlink()
    proc = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "trained" in proc.stdout + proc.stderr and zipfile.is_zipfile(best)
    # a readable zip with the members of a model but no policy in them: the cell fails when it loads it
    with zipfile.ZipFile(best, "w") as z:
        z.writestr("data", "{}")
        z.writestr("policy.pth", b"not a policy")
    (out / ResultsStore.FILE).unlink()
    proc = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == INCOMPLETE, proc.stderr
    assert "1 of 2 cells in the store (0 not run, 1 failed" in proc.stderr
    md = (out / "results.md").read_text()
    assert "**Incomplete: 1 of 2 cells** (0 not run, 1 failed" in md
    assert re.search(r"- ideal / u=2u_f tau_max=0.2 init=0.05 / ppo seed 0: ", md), md
    status = json.loads((out / "results.json").read_text())["status"]
    assert status["complete"] is False and [f["cell"][2] for f in status["failed"]] == ["ppo"]


# --- 3. a partial store ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_partial_store_says_what_is_missing(
    complete: tuple[Path, list[str]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole = build_summary(ResultsStore(complete[0], readonly=True))
    board = {e["controller"]: e for e in whole["tracks"]["ideal"]["leaderboard"]}
    assert whole["status"]["complete"] and board["lqr"]["extension"] == 4.0 and not board["lqr"]["partial"]
    assert main(["report", str(complete[0])]) == 0
    # one cell of the LQR gone: its extension is a lower bound, not a silent 1.5
    one = _copy(complete[0], tmp_path / "one")
    _delete(one, "lqr", 4.0)
    assert main(["report", str(one)]) == INCOMPLETE
    captured = capsys.readouterr()
    assert "incomplete: 3 of 4 cells in the store (1 not run, 0 failed" in captured.err
    md = (one / "results.md").read_text()
    assert "| LQR (at each speed) (*partial*: 1 of 2 cells) | 100.0% |" in md and "| ≥ 1.50 |" in md
    assert "- ideal / u=4u_f tau_max=0.2 init=0.05 / lqr seed 0" in md
    assert "reference: – (undecided: 1 classical cell(s) of this track have not run or failed)" in md
    # only the open loop at 1.5 u_f left (as after an early SIGKILL): the reference is undecided, not "none applies"
    early = _copy(complete[0], tmp_path / "early")
    _delete(early, "lqr")
    _delete(early, "open_loop", 4.0)
    summary = write_reports(early, ResultsStore(early, readonly=True))
    assert summary["tracks"]["ideal"]["reference"] is None
    assert summary["tracks"]["ideal"]["reference_rule"].startswith("undecided: 2 classical cell(s)")
    md = (early / "results.md").read_text()
    assert "no classical controller applies" not in md and "**Incomplete: 1 of 4 cells**" in md
    # no showcase cell (4 u_f) is left: no time-history figure, neither written empty nor linked
    assert not (early / "time_histories_ideal.png").exists() and "time_histories_ideal.png" not in md
    assert (early / "stabilized_ideal.png").stat().st_size > 1000


@pytest.mark.slow
def test_a_controller_not_applicable_at_some_speeds_says_so(complete: tuple[Path, list[str]], tmp_path: Path) -> None:
    folder = _copy(complete[0], tmp_path / "na")
    store = ResultsStore(folder)
    row = next(r for r in store.rows() if r["controller"] == "lqr" and r["flow_speed_ratio"] == 4.0)
    keep = {
        k: row[k]
        for k in (
            "track",
            "scenario",
            "controller",
            "seed",
            "flow_speed",
            "flow_speed_ratio",
            "max_torque",
            "init_scale",
            "episodes",
        )
    }
    store.put((row["track"], row["scenario"], "lqr", 0), {**keep, "applicable": False, "reason": "no design: test"})
    write_reports(folder)
    md = (folder / "results.md").read_text()
    assert "| LQR (at each speed) | 100.0% (of the 1 cells where it applies; n/a in 1) |" in md


def test_expected_cells_follow_the_set(tmp_path: Path) -> None:
    path = tmp_path / "b.yml"
    path.write_text(
        TINY.replace("[open_loop, lqr]", "[open_loop, lqr, ppo]").replace(
            "episodes: 3", "episodes: 3\n    seeds: [0, 4]\n    learning: {ppo: {scenario: smoke}}"
        )
    )
    bset = load_benchmark(path, "t")
    described = bset.describe()
    assert expected_keys(described) == [(t.name, sc.name, c, s) for t, sc, c, s in cell_keys(bset)]
    assert len(expected_keys(described)) == 2 * (1 + 1 + 2)
    assert expected_keys(None) is None


# --- the atomic writer and killed writers' temporaries ------------------------------------------------
def test_a_writer_that_writes_nothing_never_lands_an_empty_file(tmp_path: Path) -> None:
    target = tmp_path / "figure.png"
    target.write_bytes(b"old figure")
    with pytest.raises(RuntimeError, match=r"nothing was written for .*figure\.png"), replacing(target):
        pass  # an early return of a plotting function
    assert target.read_bytes() == b"old figure" and sorted(p.name for p in tmp_path.iterdir()) == ["figure.png"]
    with replacing(target) as tmp:
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new" and sorted(p.name for p in tmp_path.iterdir()) == ["figure.png"]


def test_temporaries_of_dead_writers_are_removed(tmp_path: Path) -> None:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    with replacing(tmp_path / "b.png") as live:  # this process's own, being written
        stale = tmp_path / live.name.replace(f".{os.getpid()}-", f".{dead.pid}-")
        stale.write_bytes(b"half a png")
        old_style = tmp_path / ".c.png.k2j4h5l6.png.partial"  # no pid in the name
        old_style.write_bytes(b"")
        live.write_bytes(b"png")
        assert sorted(remove_stale_partials(tmp_path)) == sorted([stale, old_style])
        assert live.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.png"]


# --- 4. damaged stores ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("command", "content"),
    [("report", b""), ("report", os.urandom(4096)), ("benchmark", os.urandom(4096))],
    ids=["report-empty", "report-random", "benchmark-random"],
)
def test_a_damaged_store_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str, content: bytes
) -> None:
    """(An empty file is an empty store to a benchmark, which fills it.)"""
    (tmp_path / "tiny.yml").write_text(TINY)
    db = tmp_path / "out" / ResultsStore.FILE
    db.parent.mkdir()
    db.write_bytes(content)
    argv = (
        ["report", str(tmp_path / "out")]
        if command == "report"
        else [
            "benchmark",
            "--config",
            str(tmp_path / "tiny.yml"),
            "--set",
            "t",
            "--out",
            str(tmp_path / "out"),
            "--resume",
        ]
    )
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and "\n" not in err and str(db) in err, err
    assert (
        "holds no benchmark results (an empty or foreign SQLite file"
        if not content
        else "is not a readable benchmark results store (file is not a database)"
    ) in err
    assert db.read_bytes() == content  # the report wrote nothing into it


def test_a_bad_row_is_one_line_naming_the_cell(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    store = ResultsStore(tmp_path)
    store.set_meta("set", {"name": "t"})
    store.put(("ideal", "u=2u_f tau_max=0.2 init=0.05", "lqr", 0), {"track": "ideal"})
    with sqlite3.connect(tmp_path / ResultsStore.FILE) as db:
        db.execute("UPDATE cells SET row = '{bad'")
    with pytest.raises(SystemExit) as exc:
        main(["report", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and "\n" not in err
    assert "the row of cell ideal / u=2u_f tau_max=0.2 init=0.05 / lqr seed 0 is not valid JSON" in err
    assert "DELETE FROM cells WHERE track = 'ideal'" in err and "--resume" in err


# --- 5. the resume hint ---------------------------------------------------------------------------------
def test_the_resume_hint_repeats_every_option_the_set_depends_on() -> None:
    args = build_parser().parse_args(
        ["benchmark", "--config", "my sets.yml", "--set", "tiny", "--out", "K", "--episodes", "7", "--workers", "2"]
    )
    hint = resume_command(args)
    assert hint == "flutter-env benchmark --config 'my sets.yml' --set tiny --out K --episodes 7 --workers 2 --resume"
    again = build_parser().parse_args(__import__("shlex").split(hint)[1:])
    assert (again.config, again.set, again.out, again.episodes, again.workers, again.resume) == (
        "my sets.yml",
        "tiny",
        "K",
        7,
        2,
        True,
    )


# --- 6. one process per folder ----------------------------------------------------------------------------
def test_a_second_benchmark_on_the_same_folder_is_refused(tmp_path: Path) -> None:
    (tmp_path / "tiny.yml").write_text(TINY)
    bset = load_benchmark(tmp_path / "tiny.yml", "t")
    with exclusive_lock(tmp_path / "out", "benchmark"):  # the first one, running
        with pytest.raises(FolderLockedError, match=rf"out is in use by pid {os.getpid()} .*wait for that benchmark"):
            run_benchmark(bset, tmp_path / "out")
    assert not (tmp_path / "out" / ResultsStore.FILE).exists()


@pytest.mark.slow
def test_the_lock_of_a_killed_process_does_not_block(tmp_path: Path) -> None:
    code = (
        "import os, signal, sys; from agents.storage import exclusive_lock\n"
        "with exclusive_lock(sys.argv[1]):\n    os.kill(os.getpid(), signal.SIGKILL)"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path)], env=env, timeout=120)
    assert proc.returncode == -signal.SIGKILL and "pid" in (tmp_path / ".lock").read_text()
    with exclusive_lock(tmp_path):  # taken at once
        pass


# --- 7. relative config paths ----------------------------------------------------------------------------
def test_a_learning_config_path_is_relative_to_the_benchmark_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sets = tmp_path / "sets"
    sets.mkdir()
    shutil.copy(ROOT / "agents" / "configs" / "ppo.yml", sets / "my_ppo.yml")
    (sets / "b.yml").write_text(
        TINY.replace("[open_loop, lqr]", "[ppo]").replace(
            "episodes: 3", "episodes: 3\n    learning: {ppo: {config: my_ppo.yml, scenario: smoke}}"
        )
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    bset = load_benchmark(Path("..") / "sets" / "b.yml", "t")
    assert Path(bset.learning["ppo"]["config"]) == (sets / "my_ppo.yml").resolve()


# --- 9. provenance -----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_results_record_what_produced_them(complete: tuple[Path, list[str]]) -> None:
    entries = json.loads((complete[0] / "results.json").read_text())["provenance"]
    assert len(entries) == 1
    p = entries[0]
    assert p["flutter_env"] == flutter_env.__version__ and p["libraries"]["numpy"] == np.__version__
    assert p["machine"]["cpu_count"] == os.cpu_count() and p["libraries"]["control"]
    assert p["git_commit"] is None or re.fullmatch(r"[0-9a-f]{40}", p["git_commit"])
    assert ResultsStore(complete[0], readonly=True).meta("provenance") == entries
    assert f"Produced by flutter-env {flutter_env.__version__}" in (complete[0] / "results.md").read_text()


# --- leaderboard rows a paper can cite ------------------------------------------------------------------
def test_a_table_names_its_version_config_hash_and_seeds(complete: tuple[Path, list[str]]) -> None:
    from agents.benchmark.store import config_hash

    store = ResultsStore(complete[0], readonly=True)
    summary = build_summary(store)
    c = summary["citation"]
    assert c["config_hash"] == config_hash(store.meta("set")) == store.meta("config_hash")
    assert c["flutter_env"] == [flutter_env.__version__] and c["seeds"] == [0] and c["set"] == "t"
    assert c["episode_seeds"] == [2_000_000, 2_000_002]
    md = (complete[0] / "results.md").read_text()
    assert f"**Cite as**: flutter-env {flutter_env.__version__}" in md and f"`{c['config_hash'][:16]}`" in md
    # another configuration (here one more episode per cell) has another hash
    assert config_hash({**store.meta("set"), "episodes": 4}) != c["config_hash"]


def test_report_merges_the_shards_of_one_config_and_refuses_another(
    complete: tuple[Path, list[str]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole = build_summary(ResultsStore(complete[0], readonly=True))
    config = tmp_path / "tiny.yml"
    config.write_text(TINY)
    a, b = tmp_path / "a", tmp_path / "b"  # two machines, each with its shard of the cells
    for k, folder in enumerate((a, b)):
        run_benchmark(load_benchmark(config, "t"), folder, log=lambda _: None, shard=(k, 2))
    assert {r["controller"] for r in ResultsStore(a).rows()} == {"open_loop"}  # the (track, controller) groups
    assert {r["controller"] for r in ResultsStore(b).rows()} == {"lqr"}
    assert main(["report", str(a)]) == INCOMPLETE
    merged = tmp_path / "merged"
    assert main(["report", str(merged), "--merge", str(a), str(b)]) == 0
    summary = build_summary(ResultsStore(merged, readonly=True))
    assert summary["status"]["complete"] and summary["citation"]["merged_from"] == 2
    assert summary["citation"]["config_hash"] == whole["citation"]["config_hash"]
    assert summary["tracks"]["ideal"]["leaderboard"] == whole["tracks"]["ideal"]["leaderboard"]
    assert [p["shard"] for p in summary["provenance"]] == [[0, 2], [1, 2]]
    assert "merged from 2 stores" in (merged / "results.md").read_text()
    # a store of another configuration is refused, and nothing is written
    other = _copy(complete[0], tmp_path / "other")
    ResultsStore(other).set_meta("set", {**ResultsStore(other).meta("set"), "episodes": 4})
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(["report", str(tmp_path / "refused"), "--merge", str(a), str(other)])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "different benchmark configurations (config hash" in err
    assert not (tmp_path / "refused" / ResultsStore.FILE).exists()
    with pytest.raises(SystemExit):  # nor into a store of another configuration
        main(["report", str(merged), "--merge", str(other)])
