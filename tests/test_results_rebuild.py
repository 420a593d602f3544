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


LEAGUES = sorted(p.parent.parent for p in RESULTS.glob("league/*/tables/manifest.json"))


@pytest.mark.parametrize("folder", LEAGUES, ids=lambda p: p.name)
def test_each_league_rebuilds_from_its_tables(folder, tmp_path):
    shutil.copytree(folder / "tables", tmp_path / "tables")
    out = CliRunner().invoke(app, ["report", "--from", str(tmp_path)])
    assert out.exit_code == 0, out.output
    for name in ("league.md", "league.json"):
        assert (tmp_path / name).read_bytes() == (folder / name).read_bytes(), f"{name}: rebuild it with ddrive report --from docs/results/league/{folder.name}"


def test_the_three_leagues_are_committed():
    assert [p.name for p in LEAGUES] == ["paper", "paper-mujoco", "turtlebot3-burger"]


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


@pytest.mark.parametrize("name", ["robustness", "paper-reproduction"])
def test_a_rebuild_reads_the_reference_controller_from_the_tables_and_never_simulates_it(name, tmp_path, monkeypatch):
    """The controller's figures are the packed ones: simulated again they would round differently
    on another CPU (ddrive.report.references)."""
    from ddrive.store import reference_tables as references

    def simulated(*_args, **_kwargs):
        raise AssertionError("the rebuild simulated the reference controller")

    monkeypatch.setattr(references.ReferenceTests, "of", classmethod(simulated))
    shutil.copytree(RESULTS / name / "tables", tmp_path / "tables")
    out = CliRunner().invoke(app, ["report", "--from", str(tmp_path)])
    assert out.exit_code == 0, out.output
    report = "recipes.json" if (RESULTS / name / "recipes.json").exists() else "report.md"
    assert (tmp_path / report).read_bytes() == (RESULTS / name / report).read_bytes()


def _rebuild_with_reference_table(tmp_path, change):
    """``report --from`` on a copy of the robustness pack whose reference-tests.parquet is
    ``change(table)``, its checksum in the manifest updated (a damage the checksum cannot see)."""
    import hashlib
    import json

    import pyarrow.parquet as pq

    shutil.copytree(RESULTS / "robustness" / "tables", tmp_path / "tables")
    path = tmp_path / "tables" / "reference-tests.parquet"
    pq.write_table(change(pq.read_table(path)), path)
    manifest = json.loads((tmp_path / "tables" / "manifest.json").read_text())
    manifest["tables"]["reference-tests.parquet"] = hashlib.sha256(path.read_bytes()).hexdigest()
    (tmp_path / "tables" / "manifest.json").write_text(json.dumps(manifest))
    return CliRunner().invoke(app, ["report", "--from", str(tmp_path)])


def test_a_damaged_reference_table_is_refused(tmp_path):
    import pyarrow as pa

    out = _rebuild_with_reference_table(tmp_path, lambda table: pa.concat_tables([table, table.slice(0, 3)]))  # a rollout's tests twice: not 0 … n−1
    assert out.exit_code == 4, out.output
    assert "reference-tests.parquet" in out.output and "Traceback" not in out.output


def test_the_robust_recipe_ablation_rebuilds_from_its_run_table(tmp_path):
    folder = RESULTS / "robust-recipe"
    shutil.copy(folder / "ablation-runs.parquet", tmp_path / "ablation-runs.parquet")
    done = subprocess.run([sys.executable, str(folder / "ablation.py"), "--from", str(tmp_path)], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "ablation.md").read_bytes() == (folder / "ablation.md").read_bytes(), "rebuild it with python docs/results/robust-recipe/ablation.py --from docs/results/robust-recipe"


def test_a_reference_rollout_from_other_start_states_is_refused(tmp_path):
    import pyarrow as pa

    def moved(table):
        x = table["start_x"].to_numpy().copy()
        x[0] = 99.0  # outside the world: a rollout that no scenario starts
        return table.set_column(table.column_names.index("start_x"), "start_x", pa.array(x))

    out = _rebuild_with_reference_table(tmp_path, moved)
    assert out.exit_code == 4, out.output
    assert "start states" in out.output and "Traceback" not in out.output
