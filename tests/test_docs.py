"""The documentation says what the code does: generated tables, runnable examples, a docstring for every public name."""

from __future__ import annotations

import copy
import dataclasses
import importlib
import importlib.util
import inspect
import json
import os
import pkgutil
import re
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import agents
import flutter_env
from agents.benchmark.headline import BEGIN, END, headline_tables, update_readme

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
RESULTS = DOCS / "benchmark" / "results.json"
GETTING_STARTED = DOCS / "getting-started.md"


def _results() -> dict[str, Any]:
    return json.loads(RESULTS.read_text(encoding="utf-8"))


def _readme_block(text: str) -> str:
    match = re.search(re.escape(BEGIN) + r"\n(.*?)" + re.escape(END), text, re.S)
    assert match, f"README.md lacks the generated block between {BEGIN!r} and {END!r}"
    return match.group(1)


# --- the README -------------------------------------------------------------------------------
def test_the_readme_tables_are_the_committed_results() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert _readme_block(readme) == headline_tables(_results()), (
        "README.md's benchmark tables differ from docs/benchmark/results.json: run python -m agents.benchmark.headline"
    )


def test_the_readme_is_short_and_links_into_the_site() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= 200
    for target in re.findall(r"\]\(((?:docs/|CHANGELOG)[^)#]*)", readme):
        assert (ROOT / target).is_file(), f"README.md links to {target}, which does not exist"
    for phrase in ("make benchmark", "make test", "pip install"):
        assert phrase in readme


@pytest.mark.slow
def test_the_readme_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"^```python\n(.*?)^```$", readme, re.M | re.S)
    assert len(blocks) == 1
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, Any] = {"__name__": "__readme__"}
    exec(compile(blocks[0], "README.md:python", "exec"), namespace)
    assert namespace["batch"].states.shape[1] == 100


def test_headline_tables_follow_the_results() -> None:
    results = _results()
    text = headline_tables(results)
    for name, track in results["tracks"].items():
        assert f"**`{name}`**" in text
        assert len([e for e in track["leaderboard"]]) == len(
            re.findall(r"^\| (?!controller|---)", text.split(f"**`{name}`**")[1].split("**`")[0], re.M)
        )
    changed = copy.deepcopy(results)
    first = next(iter(changed["tracks"].values()))["leaderboard"][0]
    first["total_cost_ratio"] = 0.123456
    assert "| 0.123 |" in headline_tables(changed) and "| 0.123 |" not in text
    assert headline_tables(results, heading="###").count("\n### ") == len(results["tracks"])
    with pytest.raises(ValueError, match="no tracks"):
        headline_tables({"set": {}, "tracks": {}})


def test_update_readme_writes_between_the_markers(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{BEGIN}\nold\n{END}\n\nafter\n", encoding="utf-8")
    assert update_readme(readme, RESULTS) is True
    text = readme.read_text(encoding="utf-8")
    assert _readme_block(text) == headline_tables(_results()) and text.endswith(f"{END}\n\nafter\n")
    assert update_readme(readme, RESULTS) is False
    readme.write_text("# no markers\n", encoding="utf-8")
    with pytest.raises(ValueError, match="lacks the markers"):
        update_readme(readme, RESULTS)


def test_the_version_is_the_package_metadata() -> None:
    from importlib.metadata import version

    declared = re.search(r'^version = "([^"]+)"', (ROOT / "pyproject.toml").read_text(), re.M)
    assert declared and flutter_env.__version__ == version("flutter-env") == declared.group(1)


# --- the API reference ------------------------------------------------------------------------
def _public_modules() -> list[str]:
    names = []
    for pkg in (flutter_env, agents):
        names.append(pkg.__name__)
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if not any(part.startswith("_") for part in info.name.split(".")):
                names.append(info.name)
    return names


def _own_docstring(obj: Any) -> str:
    doc = obj.__dict__.get("__doc__") if inspect.isclass(obj) else obj.__doc__
    if inspect.isclass(obj) and dataclasses.is_dataclass(obj) and (doc or "").startswith(f"{obj.__name__}("):
        return ""  # the signature dataclasses write when a class has no docstring
    return (doc or "").strip()


@pytest.mark.slow
def test_every_public_name_has_a_docstring() -> None:
    missing = []
    for name in _public_modules():
        module = importlib.import_module(name)
        if not (module.__doc__ or "").strip():
            missing.append(f"{name} (the module)")
        assert hasattr(module, "__all__"), f"{name} has no __all__"
        for attr in module.__all__:
            obj = getattr(module, attr)
            if (inspect.isclass(obj) or inspect.isroutine(obj)) and not _own_docstring(obj):
                missing.append(f"{name}.{attr}")
    assert not missing, f"public names without a docstring: {missing}"


def test_the_api_reference_documents_every_public_module() -> None:
    documented = set()
    for page in (DOCS / "api").glob("*.md"):
        documented |= set(re.findall(r"^\.\. automodule:: (\S+)", page.read_text(encoding="utf-8"), re.M))
    assert set(_public_modules()) <= documented, sorted(set(_public_modules()) - documented)


def test_the_environment_page_generates_its_keyword_table() -> None:
    page = (DOCS / "guide" / "environment.md").read_text(encoding="utf-8")
    assert "```{env-keywords}" in page
    spec = importlib.util.spec_from_file_location("flutter_docs", DOCS / "_ext" / "flutter_docs.py")
    assert spec and spec.loader
    ext = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ext)
    rst = ext.pipe_tables_to_rst(["## Arguments", "", "| a | b |", "|---|---|", "| ``x`` | 1 |", "", "after"])
    assert rst == [
        ".. rubric:: Arguments",
        "",
        "",
        ".. list-table::",
        "   :header-rows: 1",
        "",
        "   * - a",
        "     - b",
        "   * - ``x``",
        "     - 1",
        "",
        "",
        "after",
    ]


def test_the_pages_say_what_is_true_now() -> None:
    history = re.compile(
        r"\b(?:this|last|next) stop\b|\b(?:at|of) (?:that|the) stop\b|\bthe stop (?:before|after)\b"
        r"|this session|last run|machine of|legacy rev",
        re.I,
    )
    pages = [ROOT / "README.md", *DOCS.rglob("*.md")]
    found = [
        f"{p.relative_to(ROOT)}: {m.group(0)!r}"
        for p in pages
        if "_build" not in p.parts
        for m in history.finditer(p.read_text(encoding="utf-8"))
    ]
    assert not found, found


# --- the getting-started page -----------------------------------------------------------------
_FENCE = re.compile(r"^```(\{code-block\} )?(\w+)\n((?::\w+: [^\n]*\n)*)\n?(.*?)^```$", re.M | re.S)


def _blocks() -> list[tuple[str, dict[str, str], str]]:
    """``(language, options, body)`` of every fenced block of the getting-started page, in order."""
    out = []
    for m in _FENCE.finditer(GETTING_STARTED.read_text(encoding="utf-8")):
        options = dict(re.findall(r"^:(\w+): (.*)$", m.group(3), re.M))
        out.append((m.group(2), options, m.group(4)))
    return out


def test_the_install_commands_of_getting_started_exist() -> None:
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    extras = set(
        re.findall(r"^(\w+) = \[", pyproject.split("[project.optional-dependencies]")[1].split("\n[")[0], re.M)
    )
    commands = [
        line.split("#")[0].strip() for lang, _, body in _blocks() if lang == "bash" for line in body.splitlines()
    ]
    commands = [c for c in commands if c]
    assert any(c.startswith("pip install") for c in commands) and any(c.startswith("make ") for c in commands)
    for command in commands:
        words = shlex.split(command)
        if words[:2] == ["pip", "install"]:
            for spec in words[2:]:
                wanted = re.search(r"\[([\w,]+)\]", spec)
                assert wanted and set(wanted.group(1).split(",")) <= extras, command
        elif words[0] == "make":
            dry = subprocess.run(["make", "-n", *words[1:]], cwd=ROOT, capture_output=True, text=True, timeout=60)
            assert dry.returncode == 0, dry.stderr
        else:
            pytest.fail(f"an install block runs {command!r}, which this test does not know")


@pytest.mark.slow
def test_every_example_of_getting_started_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    namespace: dict[str, Any] = {"__name__": "__getting_started__"}
    ran = {"python": 0, "console": 0, "yaml": 0}
    for lang, options, body in _blocks():
        if lang == "python":
            exec(compile(body, f"{GETTING_STARTED.name}:python block {ran['python']}", "exec"), namespace)
        elif lang == "yaml":
            (tmp_path / options["caption"]).write_text(body, encoding="utf-8")
        elif lang == "console":
            for line in body.splitlines():
                if not line.startswith("$ "):
                    continue
                words = shlex.split(line[2:])
                assert words[0] == "flutter-env", line
                proc = subprocess.run(
                    [sys.executable, "-m", "agents", *words[1:]],
                    cwd=tmp_path,
                    env=env,
                    capture_output=True,
                    text=True,
                    timeout=900,
                )
                assert proc.returncode == 0, f"{line}\n{proc.stderr}"
        elif lang == "bash":
            continue  # the install commands: test_the_install_commands_of_getting_started_exist
        else:
            pytest.fail(f"a {lang} block of the getting-started page that this test cannot run")
        ran[lang] += 1
    assert ran["python"] >= 4 and ran["console"] >= 2 and ran["yaml"] == 1, ran
    assert (tmp_path / "runs" / "first-ppo" / "COMPLETE.json").is_file()
    assert (tmp_path / "results" / "first" / "results.md").is_file()
