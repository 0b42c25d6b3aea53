"""The layers hold: import-linter's contracts (pyproject.toml ``[tool.importlinter]``) over the
installed packages, imports inside functions included, so that a wrong import fails the suite."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LINT = Path(sys.executable).parent / "lint-imports"


def _lint() -> subprocess.CompletedProcess:
    return subprocess.run([str(LINT), "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_the_import_contracts_hold():
    r = _lint()
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert "0 broken" in r.stdout


def test_an_upward_import_inside_a_function_breaks_the_contracts():
    """The check can fail: a perception stage that imports an experiment lazily is reported."""
    probe = ROOT / "perception_worker" / "stages" / "_layer_probe.py"
    probe.write_text("def f():\n    from experiments import tables\n    return tables\n")
    try:
        r = _lint()
    finally:
        probe.unlink()
    assert r.returncode != 0
    assert "perception_worker.stages._layer_probe -> experiments.tables" in r.stdout
