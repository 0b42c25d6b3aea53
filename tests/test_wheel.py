"""The installed package stands on its own: a wheel built from the repository, installed into a
fresh virtual environment and run from a directory outside the checkout, runs the paper's
tables and the demo's command line (nothing installed may import ``benchmarks/`` or ``tests/``).

The fresh environment gets the project's dependencies from the suite's own environment through
a path entry (its ``.pth`` files, the editable install's among them, are not processed), so
every ``compact-nlu`` module it imports comes from the wheel.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("shared", "detectors", "simulator", "robot_agent", "perception_worker", "nlu_server", "corpus",
            "training", "experiments", "deploy")

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path, dict]:
    tmp = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(tmp / "dist"), str(ROOT)], check=True, capture_output=True, timeout=300)
    wheel = next((tmp / "dist").glob("compact_nlu-*.whl"))
    env_dir = tmp / "env"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)], check=True,
                   capture_output=True, timeout=300)
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    (site / "compact_nlu_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    outside = tmp / "elsewhere"
    outside.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env |= {"OMP_WAIT_POLICY": "PASSIVE", "CNLU_CACHE": str(ROOT / "data"),
            "PATH": f"{env_dir / 'bin'}{os.pathsep}{env.get('PATH', '')}"}
    return py, outside, env


def _run(installed, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """``python ARGS`` in the fresh environment, from outside the checkout."""
    py, outside, env = installed
    return _command(installed, str(py), *args, timeout=timeout)


def _command(installed, *cmd: str, timeout: float = 120) -> subprocess.CompletedProcess:
    _, outside, env = installed
    return subprocess.run(list(cmd), cwd=outside, env=env, capture_output=True, text=True, timeout=timeout)


def test_the_wheel_holds_the_packages_and_their_data(installed):
    r = _run(installed, "-c", "import importlib, json, sys\n"
             f"mods = {{p: importlib.import_module(p).__file__ for p in {PACKAGES!r}}}\n"
             "from detectors.cnlu import DEFAULT_MODEL\nfrom nlu_server.nlu import MODELS_DIR\n"
             "from shared.site import site_path\n"
             "print(json.dumps({'mods': mods, 'data': [str(DEFAULT_MODEL), str(MODELS_DIR), str(site_path('site1'))]}))")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for name, path in out["mods"].items():
        assert str(ROOT) not in path, f"{name} imported from the checkout ({path}), not from the wheel"
    for path in out["data"]:
        assert Path(path).exists() and str(ROOT) not in path, path


def test_the_installed_command_lines_answer_help(installed):
    bin_dir = installed[0].parent
    for cmd in ([str(bin_dir / "nlu-server"), "bench", "tables", "--help"], [str(installed[0]), "-m", "deploy.demo", "--help"],
                [str(bin_dir / "robot-agent"), "--help"], [str(bin_dir / "perception-worker"), "--help"],
                [str(bin_dir / "instruct"), "--help"], [str(bin_dir / "cnlu-router"), "--help"]):
        r = _command(installed, *cmd)
        assert r.returncode == 0, f"{cmd}: {r.stderr}"
        assert "Usage" in r.stdout, cmd


def test_the_installed_tables_run_from_outside_the_checkout(installed):
    r = _command(installed, str(installed[0].parent / "nlu-server"), "bench", "tables", "--site", "site1",
                 "--camera-every", "40", "--repeats", "1", "--json", timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    report = json.loads(r.stdout.strip().splitlines()[-1])
    rows = report["rows"]
    paper = [row for row in rows if not row.get("relation")]
    assert len(paper) == 6 and {row["site"] for row in rows} == {"site1"}
    assert all(row["same_command_as_b"] for row in rows)
    # the instructions that name an object the route shows are grounded (the blue cup is not seen)
    assert sum(row["command"]["OF+AP"] is not None for row in paper) >= 5
