"""The command line, run as a subprocess like a user would."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from flutter_env.analysis import critical_speeds
from flutter_env.params import PRESETS

# every test here runs the command line in a subprocess
pytestmark = pytest.mark.slow


def run(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "flutter_env", *args], capture_output=True, text=True, check=check, timeout=300
    )


def test_analyze_json_has_the_documented_keys() -> None:
    out = json.loads(run("analyze", "--preset", "fig2", "--json").stdout)
    for key in (
        "flutter_speed",
        "flutter_frequency",
        "divergence_speed",
        "critical_speed",
        "instability",
        "dominant_dofs",
    ):
        assert key in out
    expected = critical_speeds(PRESETS["fig2"])
    assert out["flutter_speed"] == pytest.approx(expected.flutter_speed, abs=1e-12)
    assert out["instability"] == "flutter"
    assert out["dominant_dofs"][0] == "phi1"


def test_analyze_param_override_and_text_output() -> None:
    out = json.loads(run("analyze", "--preset", "fig3", "--param", "k1=0.5", "--json").stdout)
    assert out["params"]["k1"] == 0.5
    text = run("analyze", "--preset", "fig2").stdout
    assert "flutter speed" in text and "dominated by phi1" in text


def test_analyze_reports_null_when_nothing_below_u_max() -> None:
    out = json.loads(run("analyze", "--param", "chi=0", "--json").stdout)
    assert out["flutter_speed"] is None and out["divergence_speed"] is None
    assert out["critical_speed"] is None and out["instability"] is None
    out = json.loads(run("analyze", "--u-max", "2", "--json").stdout)
    assert out["divergence_speed"] is None  # 2.83 lies above u_max


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--param", "k9=1"), "unknown parameter 'k9'"),
        (("--param", "k1"), "NAME=VALUE"),
        (("--param", "k1=abc"), "needs a number"),
        (("--param", "k1=-1"), "k1 must be > 0"),
        (("--u-max", "-2"), "expected a number > 0 and <= 1e+06, got -2"),
        (("--preset", "fig9"), "invalid choice"),
    ],
)
def test_analyze_errors_exit_2_with_a_message(args: tuple[str, ...], message: str) -> None:
    proc = run("analyze", *args, check=False)
    assert proc.returncode == 2
    assert message in proc.stderr


@pytest.mark.slow
def test_reproduce_writes_figures_and_report(tmp_path: Path) -> None:
    proc = run("reproduce", "--out", str(tmp_path), "--n-speeds", "401")
    assert "fig2: flutter" in proc.stdout
    for name in ("fig2.png", "fig3.png", "fig2_quasi_steady.png", "fig3_quasi_steady.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    report = (tmp_path / "report.md").read_text()
    assert "| flutter speed u_f | ≈ 0.55 |" in report
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["fig3"]["flutter_speed"] == pytest.approx(
        critical_speeds(PRESETS["fig3"], u_max=5).flutter_speed, abs=1e-12
    )
    assert results["fig2"]["paper"]["flutter_speed"] == 0.55
    qs = critical_speeds(PRESETS["fig2"].replace(aero="quasi-steady"), u_max=5)
    assert results["fig2"]["quasi_steady"]["flutter_speed"] == pytest.approx(qs.flutter_speed, abs=1e-12)
    assert "| fig3 | quasi-steady | divergence at 0.8944 |" in report


def test_analyze_quasi_steady_and_uncertainty() -> None:
    proc = run("analyze", "--aero", "quasi-steady", "--json")
    assert json.loads(proc.stdout)["flutter_speed"] == pytest.approx(2.7588489818, abs=1e-9)
    proc = run("analyze", "--uncertainty", "k1=0.2", "g1=0.8:1.2", "--samples", "40", "--json")
    out = json.loads(proc.stdout)
    assert out["n"] == 40 and out["uncertainty"] == {"k1": 0.2, "g1": [0.8, 1.2]}
    median = out["quantiles"]["flutter_speed"][out["quantiles"]["q"].index(0.5)]
    assert 0.12 < median < 0.19
    bad = run("analyze", "--uncertainty", "k9=0.2", check=False)
    assert bad.returncode == 2 and "NAME=SPREAD" in bad.stderr


def test_lco_writes_a_diagram_and_json(tmp_path: Path) -> None:
    proc = run(
        "lco",
        "--lift",
        "stall",
        "--stall-angle",
        "0.1",
        "--speed-range",
        "1.4",
        "2.0",
        "--n-speeds",
        "3",
        "--t-end",
        "600",
        "--out",
        str(tmp_path),
        "--json",
    )
    data = json.loads(proc.stdout)
    assert data["flutter_speed"] == pytest.approx(0.15175129, abs=1e-7)
    amp = data["up"]["amplitude"]
    assert len(amp) == 3 and 0.05 < amp[0] < amp[1] < amp[2] < 0.6  # a stable cycle growing with u
    assert (tmp_path / "lco.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = run("lco", "--cubic-stiffness", "q9=1", "--out", str(tmp_path), check=False)
    assert bad.returncode == 2 and "cubic_stiffness keys must be among" in bad.stderr
