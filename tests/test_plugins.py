"""A third-party package adds a controller and a backend with one entry-point table each.

``tests/plugin_example`` is installed (``pip install --target``) into a temporary directory;
delta4, run with that directory on its path, evaluates the plugin's controller on the plugin's
backend. No file of delta4 names either.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "tests" / "plugin_example"
NAMES = ("gravity-pd", "decoupled", "delta4_plugin_example", "GravityPD", "DecoupledJoints")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory: pytest.TempPathFactory) -> str:
    target = tmp_path_factory.mktemp("plugin-site")
    cmd = [
        sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
        "--target", str(target), str(PLUGIN),
    ]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return str(target)


def _delta4(args: list[str], path: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": path}
    cmd = [sys.executable, "-m", "delta4_env.cli.main", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=path)


def test_the_plugin_controller_runs_on_the_plugin_backend(plugin_path: str) -> None:
    done = _delta4(
        ["evaluate", "--controller", "gravity-pd", "--backend", "decoupled",
         "--disturbance", "friction", "--duration", "1", "--json"],
        plugin_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    record = json.loads(done.stdout)
    assert record["controller"] == "gravity-pd" and record["backend"] == "decoupled"
    assert record["steps"] == 1000 and not record["terminated"]
    assert max(record["tracking_rmse_deg"]) < 1.0  # it tracks the circle, roughly


def test_help_and_errors_list_the_plugin(plugin_path: str) -> None:
    done = _delta4(["evaluate", "--help"], plugin_path)
    assert "gravity-pd" in done.stdout and "decoupled" in done.stdout
    done = _delta4(["evaluate", "--controller", "nosuch", "--duration", "0.1"], plugin_path)
    assert done.returncode == 2
    assert "gravity-pd" in done.stderr and "Traceback" not in done.stderr


def test_the_plugin_is_invisible_without_its_install() -> None:
    done = _delta4(["evaluate", "--backend", "decoupled", "--duration", "0.1"], str(ROOT))
    assert done.returncode == 2
    assert "unknown backend 'decoupled'" in done.stderr


def test_no_file_of_delta4_names_the_plugin() -> None:
    files = [ROOT / "pyproject.toml", ROOT / "README.md"]
    for package in ("delta4_env", "baselines", "agents"):
        files += sorted((ROOT / package).rglob("*.py"))
    hits = [(f, n) for f in files for n in NAMES if n in f.read_text()]
    assert hits == []
