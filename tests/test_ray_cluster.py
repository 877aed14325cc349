"""The benchmark on a real two-node Ray cluster, started on this machine with ``ray start`` (issue 29).

A head and a second node (one CPU each, their own ports and temporary folders) run a tiny set
through ``flutter-env benchmark --ray-address``; the cells must have run on both nodes (each
cell records its node) and their rows must equal a sequential run's. The cluster's processes
are this test's own: each ``ray start --block`` leads a process group of its own, stopped by its
id at the end, and any process left that names the test's temporary folder is ended by its pid.
About a minute on 2 cores: marked ``cluster`` (``make test-cluster``), skipped without Ray.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("ray")
pytestmark = pytest.mark.cluster

ROOT = Path(__file__).resolve().parent.parent
RAY = Path(sys.executable).with_name("ray")
TINY = """
tracks:
  ideal: {env: {}}
sets:
  t:
    tracks: [ideal]
    controllers: [open_loop, lqr_fixed, lqr]
    episodes: 2
    grid: {speed_factors: [2.0, 3.0, 4.0], max_torques: [0.2], init_scales: [0.05]}
"""


def _ephemeral_low() -> int:
    """The lowest port the OS hands out for port 0 (Linux: ip_local_port_range; 32768 elsewhere)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def _free_ports(n: int) -> list[int]:
    socks = []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    path = env.get("PYTHONPATH")
    env.update(
        PYTHONPATH=str(ROOT) + (os.pathsep + path if path else ""),
        OPENBLAS_NUM_THREADS="1",
        OMP_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        RAY_USAGE_STATS_ENABLED="0",
        PYTHONUNBUFFERED="1",
    )
    return env


def _ours(tag: str) -> list[int]:
    """The pids of the processes whose command line names this test's folder ``tag``."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        with contextlib.suppress(OSError):
            if tag.encode() in (entry / "cmdline").read_bytes():
                pids.append(int(entry.name))
    return pids


@contextlib.contextmanager
def _cluster() -> Iterator[tuple[str, Path]]:
    """A head and a second node on this machine; yields the head's address and the folder of both nodes."""
    if not RAY.is_file():
        pytest.skip(f"no ray command beside {sys.executable}")
    base = Path(tempfile.mkdtemp(prefix="fe-ray-", dir="/tmp"))  # short: Ray's socket paths must fit 107 bytes
    ports = iter(_free_ports(16))
    head_port = next(ports)
    env = _env()
    procs: list[subprocess.Popen] = []

    def node(name: str, *args: str) -> None:
        log = (base / f"{name}.log").open("w")
        # each node its own range of worker ports, outside the OS's ephemeral range (below it, or
        # above Linux's usual top 60999), which the other ports (port 0 picks) come from
        low = _ephemeral_low()
        wlo = (low - 400 if low >= 10400 else 61000) + 200 * len(procs)
        common = [
            "--block",
            "--num-cpus=1",
            "--object-store-memory=80000000",
            f"--temp-dir={base / name}",
            f"--node-manager-port={next(ports)}",
            f"--object-manager-port={next(ports)}",
            f"--dashboard-agent-listen-port={next(ports)}",
            f"--dashboard-agent-grpc-port={next(ports)}",
            f"--runtime-env-agent-port={next(ports)}",
            f"--metrics-export-port={next(ports)}",
            f"--min-worker-port={wlo}",
            f"--max-worker-port={wlo + 199}",
            "--disable-usage-stats",
        ]
        procs.append(
            subprocess.Popen(
                [str(RAY), "start", *args, *common],
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # its own process group, which the end of the test stops
            )
        )

    address = f"127.0.0.1:{head_port}"
    try:
        node(
            "head",
            "--head",
            f"--port={head_port}",
            "--include-dashboard=false",
        )
        _wait_for_nodes(address, 1, env, procs, base)
        node("second", f"--address={address}")
        _wait_for_nodes(address, 2, env, procs, base)
        yield address, base
    finally:
        for p in reversed(procs):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=10)
        for p in procs:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
        for pid in _ours(str(base)):  # a process of the cluster outside those groups, by its id
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        shutil.rmtree(base, ignore_errors=True)


def _wait_for_nodes(address: str, n: int, env: dict[str, str], procs: list[subprocess.Popen], base: Path) -> None:
    """Until the last ``ray start`` says it runs (its log's "block forever" line), then until the cluster has ``n``
    live nodes (a driver's count)."""
    log = base / ("head.log" if n == 1 else "second.log")
    deadline = time.monotonic() + 120
    while "block forever" not in log.read_text():
        if any(p.poll() is not None for p in procs) or time.monotonic() > deadline:
            logs = "\n".join(f"{f.name}: {f.read_text()[-2000:]}" for f in base.glob("*.log"))
            pytest.fail(f"a ray start exited or did not start within 120 s:\n{logs}")
        time.sleep(0.5)
    code = (
        "import ray, sys, time; ray.init(address=sys.argv[1], log_to_driver=False); t = time.monotonic()\n"
        "while sum(x['Alive'] for x in ray.nodes()) < int(sys.argv[2]) and time.monotonic() < t + 60: time.sleep(0.5)\n"
        "print(sum(x['Alive'] for x in ray.nodes()))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, address, str(n)], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.stdout.strip().splitlines()[-1:] == [str(n)], out.stderr[-2000:]


def _bench(config: Path, out: Path, *extra: str) -> dict:
    proc = subprocess.run(
        [sys.executable, "-m", "agents", "benchmark", "--config", str(config), "--set", "t", "--out", str(out), *extra],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads((out / "results.json").read_text())


def test_benchmark_cells_run_on_both_nodes_of_a_ray_cluster_as_sequentially(tmp_path: Path) -> None:
    config = tmp_path / "tiny.yml"
    config.write_text(TINY)
    sequential = _bench(config, tmp_path / "sequential")
    with _cluster() as (address, _):
        clustered = _bench(config, tmp_path / "cluster", "--ray-address", address)
    nodes = {c["node"] for c in clustered["cells"]}
    assert len(nodes) == 2 and None not in nodes, nodes  # every cell on a Ray node, and both nodes used
    assert {c["node"] for c in sequential["cells"]} == {None}

    def measured(results: dict) -> dict:
        return {
            (c["track"], c["scenario"], c["controller"]): {k: v for k, v in c.items() if k not in ("seconds", "node")}
            for c in results["cells"]
        }

    assert len(measured(clustered)) == 9 and measured(clustered) == measured(sequential)
    assert clustered["tracks"] == sequential["tracks"]
    assert clustered["provenance"][-1]["ray_address"] == address
