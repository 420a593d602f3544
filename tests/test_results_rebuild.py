"""The committed results rebuild from their committed tables alone, byte for byte (issue 28)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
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


PUBLISHED = sorted(p.parent.parent for p in RESULTS.glob("**/tables/manifest.json") if '"ddrive-results/1"' in p.read_text())
"""Every committed folder that ``ddrive report --tables`` wrote."""


@pytest.mark.parametrize("folder", PUBLISHED, ids=lambda p: str(p.relative_to(RESULTS)))
def test_each_published_report_rebuilds_from_its_tables_alone(folder, tmp_path):
    """``ddrive report --from FOLDER`` in another folder, without a store: every page and JSON
    file is the committed one, byte for byte (the figures are drawn again; their PNG bytes
    depend on the matplotlib version, so they are checked for being there)."""
    shutil.copytree(folder / "tables", tmp_path / "tables")
    out = CliRunner().invoke(app, ["report", "--from", str(tmp_path)])
    assert out.exit_code == 0, out.output
    committed = {p.name for p in folder.iterdir() if p.suffix in (".md", ".json", ".png") and p.name != "README.md"}
    rebuilt = {p.name for p in tmp_path.iterdir() if p.suffix in (".md", ".json", ".png")}
    assert committed <= rebuilt, f"not rebuilt: {sorted(committed - rebuilt)}"
    for name in sorted(n for n in committed if not n.endswith(".png")):
        assert (tmp_path / name).read_bytes() == (folder / name).read_bytes(), f"{name}: rebuild it with ddrive report --from {folder.relative_to(ROOT)}"


def test_at_least_the_reward_study_is_published():
    assert RESULTS / "reward-study" in PUBLISHED
