"""The repository passes its own lint (ruff.toml: ament_flake8's and ament_pep257's rules)."""
import subprocess
import sys

from repo_paths import ROOT


def test_ruff_reports_nothing():
    out = subprocess.run([sys.executable, '-m', 'ruff', 'check', '--no-cache', '.'], cwd=ROOT,
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-8000:] + out.stderr[-2000:]
