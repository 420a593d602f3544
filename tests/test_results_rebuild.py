"""The committed results rebuild from their committed tables alone, byte for byte (issue 28)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from ddrive.cli import app

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"


def test_the_held_out_report_rebuilds_from_its_tables(tmp_path):
    shutil.copytree(RESULTS / "held-out" / "tables", tmp_path / "tables")
    out = CliRunner().invoke(app, ["report", "--from", str(tmp_path)])
    assert out.exit_code == 0, out.output
    for name in ("report.md", "report.json"):
        assert (tmp_path / name).read_bytes() == (RESULTS / "held-out" / name).read_bytes(), f"{name}: rebuild it with ddrive report --from docs/results/held-out"


def test_the_sb3_crosscheck_rebuilds_from_its_results(tmp_path):
    shutil.copy(RESULTS / "sb3-crosscheck" / "results.json", tmp_path / "results.json")
    done = subprocess.run([sys.executable, str(ROOT / "examples" / "sb3_crosscheck.py"), "--out", str(tmp_path), "--from-results"], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "generated.md").read_bytes() == (RESULTS / "sb3-crosscheck" / "generated.md").read_bytes()


def test_the_reward_study_reanalysis_is_its_committed_text(tmp_path):
    folder = tmp_path / "reward-study"
    folder.mkdir()
    for name in ("rewards.json", "reanalysis.py"):
        shutil.copy(RESULTS / "reward-study" / name, folder / name)
    done = subprocess.run([sys.executable, str(folder / "reanalysis.py")], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert (folder / "reanalysis.md").read_bytes() == (RESULTS / "reward-study" / "reanalysis.md").read_bytes()
