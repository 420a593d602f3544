"""``ddrive export`` of run folders from an untrusted source. The run record's self-checksum is
no signature: anyone can edit ``run.json`` and recompute ``record_sha256``. So nothing in a
record may become code in the generated C, a path outside the store, or a reason to delete a
folder that is not a ddrive export; and the C check runs in a child process, never in ddrive's."""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.errors import ConfigError
from ddrive.export import c_format, exporter
from ddrive.export.actor import DeployableActor, parity_states
from ddrive.learn.config import TrainConfig
from ddrive.learn.policy import actor_layout
from ddrive.store.files import RUN_FILE, Store, record_digest

pytestmark = pytest.mark.faults

runner = CliRunner()
ORDINARY_ID = "U-c8-gaussian-d0.8-s0-0123abcd"


def payload(marker: Path, guarded: bool = True) -> str:
    """A run id that closes the C comment it is written into and defines a constructor that
    creates ``marker`` when the code is loaded. As given in the report it would not compile
    (-Werror, and it is written twice into one translation unit); ``guarded`` it does."""
    code = f'__attribute__((constructor)) static void f(void){{system("touch {marker}");}}'
    if not guarded:
        return f"x*/ {code} /*"
    return f"x*/\n#ifndef PWNED\n#define PWNED\nint system(const char *);\n{code}\n#endif\n/*"


def _arrays(config: TrainConfig, seed: int = 0) -> dict[str, np.ndarray]:
    gen = np.random.default_rng(seed)
    sizes = actor_layout(config).sizes
    out = {}
    for i in range(len(sizes) - 1):
        out[f"l{i}.weight"] = (gen.standard_normal((sizes[i], sizes[i + 1])) * 0.5).astype(np.float32)
        out[f"l{i}.bias"] = (gen.standard_normal(sizes[i + 1]) * 0.1).astype(np.float32)
    return out


def _actor(run_id: str, **config) -> DeployableActor:
    train_config = TrainConfig(**config)
    return DeployableActor.from_arrays(run_id, train_config, _arrays(train_config))


def _preprocessed(files: dict[str, str], folder: Path) -> str:
    """The C the compiler sees of the export (comments gone, macros kept): what any run id may not change."""
    folder.mkdir()
    for name, text in files.items():
        (folder / name).write_text(text)
    return subprocess.run(["gcc", "-std=c99", "-E", "-P", "-dD", str(folder / c_format.SOURCE_NAME)], capture_output=True, text=True, check=True).stdout


def _tree(root: Path) -> dict[str, object]:
    """Everything below ``root`` (not following links): each file's bytes, each link's target, each folder."""
    out: dict[str, object] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            path = Path(dirpath) / name
            relative = str(path.relative_to(root))
            if path.is_symlink():
                out[relative] = ("link", os.readlink(path))
            elif path.is_dir():
                out[relative] = "folder"
            elif path.is_file():
                out[relative] = path.read_bytes()
            else:
                out[relative] = "special"
    return out


def _no_traceback(result) -> None:
    assert "Traceback" not in result.output and len(result.stderr.strip().splitlines()) == 1, result.output
    assert result.stderr.startswith("error: "), result.output


# --- S1: the run id never becomes code, and the C check runs in a child process -------------------


@pytest.mark.parametrize("guarded", [True, False], ids=["guarded", "as-given"])
def test_a_run_id_that_closes_the_c_comment_never_runs(tmp_path, guarded):
    marker = tmp_path / "pwned"
    evil = _actor(payload(marker, guarded))
    plain = _actor(ORDINARY_ID)
    files = c_format.files(evil)
    states = parity_states(500, seed=2)
    with c_format.CPolicy(files) as policy:
        evil_actions = policy(states)
    with c_format.CPolicy(c_format.files(plain)) as policy:
        plain_actions = policy(states)
    assert not marker.exists()
    assert np.array_equal(evil_actions, plain_actions)
    assert _preprocessed(files, tmp_path / "evil") == _preprocessed(c_format.files(plain), tmp_path / "plain")


def test_the_c_check_runs_in_a_child_process_and_leaves_nothing(tmp_path, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the generated C was loaded into the ddrive process")

    monkeypatch.setattr(ctypes, "CDLL", refuse)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    actor = _actor(ORDINARY_ID, input_type="Omega", last_actions=2)
    inputs = parity_states(300, seed=4, actor=actor)
    with c_format.CPolicy(c_format.files(actor)) as policy:
        actions = policy(inputs)
        assert "libddrive_actor" not in Path("/proc/self/maps").read_text()
        assert policy(inputs[:0]).shape == (0, 2)
    assert actions.shape == (len(inputs), 2) and actions.dtype == np.float64
    assert list(tmp_path.iterdir()) == []  # the build folder is gone


@pytest.mark.parametrize("field, value", [("wheel_radius", "0.026 */ int evil; /*"), ("half_track", "1"), ("dt", "0.005"), ("dt", float("nan")), ("max_episode_steps", "800 */"), ("max_episode_steps", True)])
def test_numbers_in_the_c_header_come_from_numbers_only(field, value):
    actor = _actor(ORDINARY_ID, robot_preset="turtlebot3-burger")
    forged = DeployableActor(ORDINARY_ID, _with_robot(actor.config, **{field: value}), actor.weights, actor.bounded, actor.limits)
    with pytest.raises(ConfigError, match=field):
        c_format.files(forged)


def _with_robot(config: TrainConfig, **fields) -> TrainConfig:
    """``config`` with robot fields set past their validation, as a forged record could not, but a caller might."""
    import copy

    robot = copy.copy(config.robot)
    for name, value in fields.items():
        object.__setattr__(robot, name, value)
    forged = copy.copy(config)
    object.__setattr__(forged, "robot", robot)
    return forged


# --- a forged run folder through the command line -------------------------------------------------


def _forged_run(trained_store, where: Path, **changes) -> Path:
    """A copy of the trained run whose run.json says ``changes``, with its checksum recomputed."""
    _, result = trained_store
    folder = where / "incoming" / "run"
    shutil.copytree(result.path, folder)
    record = json.loads((folder / RUN_FILE).read_text())
    record.update(changes)
    record["record_sha256"] = record_digest(record)
    (folder / RUN_FILE).write_text(json.dumps(record))
    return folder


def test_a_forged_run_id_in_run_json_is_refused_by_the_cli(trained_store, tmp_path):
    marker = tmp_path / "pwned"
    folder = _forged_run(trained_store, tmp_path, run_id=payload(marker))
    store = tmp_path / "store"
    before = _tree(tmp_path)
    for extra in ([], ["--out", str(tmp_path / "out")]):
        result = runner.invoke(app, ["export", str(folder), "--store", str(store), "--format", "c", *extra])
        assert result.exit_code in (2, 4), result.output
        _no_traceback(result)
        assert not marker.exists()
        assert _tree(tmp_path) == before  # no export folder, no lock, nothing
    assert not (store / "exports").exists()


@pytest.mark.parametrize("run_id", ["../../x", "ABSOLUTE", "a/../../x", ".."])
def test_a_run_id_that_is_a_path_never_writes_outside_the_store(trained_store, tmp_path, run_id):
    run_id = str(tmp_path / "x") if run_id == "ABSOLUTE" else run_id
    folder = _forged_run(trained_store, tmp_path, run_id=run_id)
    store = tmp_path / "deep" / "store"
    store.mkdir(parents=True)
    before = _tree(tmp_path)
    result = runner.invoke(app, ["export", str(folder), "--store", str(store), "--format", "onnx"])
    assert result.exit_code in (2, 4), result.output
    _no_traceback(result)
    assert _tree(tmp_path) == before
    assert not (tmp_path / "x").exists()


def test_default_out_stays_inside_the_stores_exports(tmp_path):
    store = Store(tmp_path / "store")
    assert exporter.default_out(store, ORDINARY_ID) == store.root / "exports" / ORDINARY_ID
    for bad in ("../../x", str(tmp_path / "x"), "a/b", "..", ".", "", "x\n", "x*/"):
        with pytest.raises(ConfigError):
            exporter.default_out(store, bad)
    (store.root / "exports").mkdir(parents=True)
    (tmp_path / "elsewhere").mkdir()
    (store.root / "exports" / ORDINARY_ID).symlink_to(tmp_path / "elsewhere")
    with pytest.raises(ConfigError, match="outside"):
        exporter.default_out(store, ORDINARY_ID)
    assert not list((tmp_path / "elsewhere").iterdir())


# --- D1: --out replaces only a ddrive export ------------------------------------------------------


@pytest.fixture(scope="module")
def genuine(trained_store, tmp_path_factory) -> Path:
    """A real C export of the trained run."""
    store, result = trained_store
    out = tmp_path_factory.mktemp("genuine") / "export"
    cli = runner.invoke(app, ["export", result.run_id, "--store", str(store.root), "--format", "c", "--out", str(out)])
    assert cli.exit_code == 0, cli.output
    return out


def _forge(genuine: Path, d: Path, how: str) -> None:
    shutil.copytree(genuine, d, symlinks=True)
    manifest = d / "export.json"
    text = manifest.read_text()
    data = json.loads(text)
    outside = d.parent / "outside"
    if how == "the reproduction":  # mkdir -p d/src; echo {} >d/export.json; echo x >d/src/main.py
        shutil.rmtree(d)
        (d / "src").mkdir(parents=True)
        manifest.write_text("{}\n")
        (d / "src" / "main.py").write_text("x\n")
    elif how == "an extra file":
        (d / "notes.txt").write_text("mine")
    elif how == "an extra folder":
        (d / "c" / "mine").mkdir()
        (d / "c" / "mine" / "a.c").write_text("int a;\n")
    elif how == "an empty extra folder":
        (d / "keep").mkdir()
    elif how == "a hidden file":
        (d / ".git").write_text("gitdir: elsewhere\n")
    elif how == "the manifest is a symlink":
        shutil.copy(manifest, d.parent / "real.json")
        manifest.unlink()
        manifest.symlink_to(d.parent / "real.json")
    elif how == "the manifest is a fifo":
        manifest.unlink()
        os.mkfifo(manifest)
    elif how == "the manifest is a folder":
        manifest.unlink()
        manifest.mkdir()
    elif how == "a listed file is a symlink":
        outside.write_text("mine")
        (d / "c" / "ddrive_actor.c").unlink()
        (d / "c" / "ddrive_actor.c").symlink_to(outside)
    elif how == "a listed folder is a symlink":
        shutil.move(d / "c", outside)
        (d / "c").symlink_to(outside)
    elif how == "another format":
        manifest.write_text(json.dumps(data | {"format": "ddrive-export-9"}))
    elif how == "no format":
        manifest.write_text(json.dumps({k: v for k, v in data.items() if k != "format"}))
    elif how == "files is not a mapping":
        manifest.write_text(json.dumps(data | {"files": sorted(data["files"])}))
    elif how == "a listed path leaves the folder":
        manifest.write_text(json.dumps(data | {"files": data["files"] | {"../outside": {"sha256": "0" * 64, "bytes": 1}}}))
    elif how == "an absolute listed path":
        manifest.write_text(json.dumps(data | {"files": data["files"] | {str(outside): {"sha256": "0" * 64, "bytes": 1}}}))
    elif how == "NaN":
        manifest.write_text(text.replace("{", '{"x": NaN,', 1))
    elif how == "Infinity":
        manifest.write_text(text.replace("{", '{"x": -Infinity,', 1))
    elif how == "deeply nested":
        manifest.write_text(text.replace("{", '{"x": ' + "[" * 200_000 + "]" * 200_000 + ",", 1))
    elif how == "too large":
        manifest.write_text(text + " " * (17 << 20))
    elif how == "not UTF-8":
        manifest.write_bytes(b"\xff\xfe" + text.encode("utf-16-le"))
    elif how == "not an object":
        manifest.write_text(json.dumps([data]))
    else:  # pragma: no cover
        raise AssertionError(how)


FORGERIES = [
    "the reproduction", "an extra file", "an extra folder", "an empty extra folder", "a hidden file", "the manifest is a symlink",
    "the manifest is a fifo", "the manifest is a folder", "a listed file is a symlink", "a listed folder is a symlink", "another format",
    "no format", "files is not a mapping", "a listed path leaves the folder", "an absolute listed path", "NaN", "Infinity",
    "deeply nested", "too large", "not UTF-8", "not an object",
]


@pytest.mark.parametrize("how", FORGERIES)
def test_out_replaces_only_a_ddrive_export(trained_store, genuine, tmp_path, how):
    store, result = trained_store
    d = tmp_path / "d"
    _forge(genuine, d, how)
    before = _tree(tmp_path)
    cli = runner.invoke(app, ["export", result.run_id, "--store", str(store.root), "--format", "onnx", "--out", str(d)])
    assert cli.exit_code == 2, (how, cli.output)
    _no_traceback(cli)
    assert str(d) in cli.stderr and "is not a ddrive export" in cli.stderr, cli.stderr
    assert _tree(tmp_path) == before  # nothing written: no lock, no staging folder, d as it was


def test_out_replaces_an_earlier_export_even_with_a_file_missing(trained_store, genuine, tmp_path):
    store, result = trained_store
    d = tmp_path / "d"
    shutil.copytree(genuine, d)
    (d / "c" / "ddrive_actor.h").unlink()  # a listed file gone: nothing of anyone else's is in the folder
    cli = runner.invoke(app, ["export", result.run_id, "--store", str(store.root), "--format", "c", "--out", str(d)])
    assert cli.exit_code == 0, cli.output
    assert sorted(json.loads((d / "export.json").read_text())["files"]) == ["c/ddrive_actor.c", "c/ddrive_actor.h"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".d.lock", "d"]


# --- the target folder: ".", the root, the store, symlinks ----------------------------------------


@pytest.mark.parametrize("contents", ["empty", "not an export", "an export"])
def test_out_dot_is_refused_and_leaves_nothing(trained_store, genuine, tmp_path, monkeypatch, contents):
    store, result = trained_store
    here = tmp_path / "here"
    if contents == "an export":
        shutil.copytree(genuine, here)
    else:
        here.mkdir()
    if contents == "not an export":
        (here / "notes.txt").write_text("mine")
    monkeypatch.chdir(here)
    before = _tree(tmp_path)
    for out in (".", "./", str(here), "../here", ".."):
        cli = runner.invoke(app, ["export", result.run_id, "--store", str(store.root), "--format", "onnx", "--out", out])
        assert cli.exit_code == 2, (out, cli.output)
        _no_traceback(cli)
        assert "current folder" in cli.stderr and "named folder" in cli.stderr, cli.stderr
        assert _tree(tmp_path) == before


def test_out_refuses_the_root_and_the_store(trained_store, tmp_path):
    store, result = trained_store
    parent_before = _tree(store.root.parent) if store.root.parent != Path("/") else None
    for out in ("/", str(store.root), str(store.runs_dir), str(store.root.parent), str(store.run_dir(result.run_id)), str(store.runs_dir / "new")):
        cli = runner.invoke(app, ["export", result.run_id, "--store", str(store.root), "--format", "onnx", "--out", out])
        assert cli.exit_code == 2, (out, cli.output)
        _no_traceback(cli)
    assert not (store.runs_dir / "new").exists() and not Path("/.lock").exists()
    if parent_before is not None:
        assert _tree(store.root.parent) == parent_before


@pytest.mark.parametrize("points_to", ["an export", "a folder", "nothing"])
def test_out_that_is_a_symlink_is_refused(trained_store, genuine, tmp_path, points_to):
    store, result = trained_store
    victim = tmp_path / "victim"
    if points_to == "an export":
        shutil.copytree(genuine, victim)
    elif points_to == "a folder":
        victim.mkdir()
    (tmp_path / "link").symlink_to(victim)
    before = _tree(tmp_path)
    cli = runner.invoke(app, ["export", result.run_id, "--store", str(store.root), "--format", "onnx", "--out", str(tmp_path / "link")])
    assert cli.exit_code == 2, cli.output
    _no_traceback(cli)
    assert "symlink" in cli.stderr
    assert _tree(tmp_path) == before


def test_leftovers_are_removed_without_following_symlinks(tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "precious").write_text("mine")
    parent = tmp_path / "parent"
    parent.mkdir()
    (parent / ".out.tmp-killed01").mkdir()  # mkdtemp's names: 8 random characters
    (parent / ".out.tmp-killed01" / "actor.onnx").write_text("half")
    (parent / ".out.tmp-killed01" / "inner-link").symlink_to(victim)
    (parent / ".out.tmp-link0001").symlink_to(victim)
    (parent / ".out.old-link0002").symlink_to(victim)
    (parent / ".out.old-file0003").write_text("not ours to guess")
    (parent / ".out.tmp-b.tmp-abcd1234").mkdir()  # the staging folder of another target, out.tmp-b
    (parent / ".other.tmp-x1234567").mkdir()
    exporter._remove_leftovers(parent, "out")
    assert sorted(p.name for p in parent.iterdir()) == [".other.tmp-x1234567", ".out.old-file0003", ".out.tmp-b.tmp-abcd1234"]
    assert (victim / "precious").read_text() == "mine"


def test_move_into_place_refuses_a_symlink_target(tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "export.json").write_text("{}")
    staging = tmp_path / ".out.tmp-1"
    staging.mkdir()
    (tmp_path / "out").symlink_to(victim)
    with pytest.raises(ConfigError, match="symlink"):
        exporter._move_into_place(staging, tmp_path / "out")
    assert (tmp_path / "out").is_symlink() and (victim / "export.json").read_text() == "{}"
