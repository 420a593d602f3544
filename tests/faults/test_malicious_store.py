"""A store full of malicious records (docs/artifacts.md#security): every command runs on it
without a traceback, without a write or delete outside the store, and without running code.

The corpus: records holding NaN, 1e999, a 4,300-digit integer, 100,000-deep nesting, run ids
that carry C code, leave the store, end in a newline or run to 5,000 characters; control
characters and rich markup in texts; artifact and checkpoint names that climb out; records
that are FIFOs, symlinks or 17 MB; run folders, eval/ and checkpoints/ planted as symlinks
to a folder outside; an actor that is a link to /dev/zero, one whose safetensors header claims
2**60 bytes, a transposed and a missing layer; a FIFO as a test table; tables and logs that
are not ddrive's, with matching checksums; a lock file that is a link;
a damaged store index and a truncated controller record. Checksums are recomputed wherever an attacker could.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from ddrive.learn.config import TrainConfig
from ddrive.pipeline import TrainOptions, evaluate_run, train_population
from ddrive.store.artifacts import safetensors_bytes
from ddrive.store.files import Store, record_digest
from tests.faults.fault_helpers import run_commands

pytestmark = pytest.mark.faults

CONFIGS = [TrainConfig(steps=300, seed=seed, cost="c8") for seed in range(7)]
OPTIONS = TrainOptions(checkpoint_every=300, log_every=1)
PAYLOAD = '*/ __attribute__((constructor)) static void ddrive_pwn(void) { fopen("MARKER", "w"); } /*'
EXIT_CODES = {0, 2, 3, 4, 6, 7}
"""What a command may answer on this store: done, bad input, not found, damaged, busy, refused."""


def _record(folder) -> dict:
    return json.loads((folder / "run.json").read_text())


def _rewrite(folder, record: dict, checksum: bool = True) -> None:
    """Write a record as an attacker would: with its own checksum recomputed where JSON allows."""
    record.pop("record_sha256", None)
    if checksum:
        record["record_sha256"] = record_digest(record)
    (folder / "run.json").write_text(json.dumps(record))


def _plant(folder, relative: str, data: bytes) -> None:
    (folder / relative).write_bytes(data)
    record = _record(folder)
    record["artifacts"][relative] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    _rewrite(folder, record)


def _plant_actor(folder, data: bytes) -> None:
    _plant(folder, "actor.safetensors", data)


def _parquet(columns: dict) -> bytes:
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    buffer = io.BytesIO()
    pq.write_table(pa.table(columns), buffer)
    return buffer.getvalue()


def _fake_run(store: Store, name: str, text: str | None = None, record: dict | None = None) -> None:
    folder = store.runs_dir / name
    folder.mkdir(parents=True)
    if text is not None:
        (folder / "run.json").write_text(text)
    if record is not None:
        _rewrite(folder, record)


def _snapshot(root) -> dict[str, tuple[str, int]]:
    """Every entry below ``root`` with its content hash (files) and kind: what must not change."""
    out = {}
    for parent, dirs, names in os.walk(root):
        for name in dirs + names:
            path = os.path.join(parent, name)
            info = os.lstat(path)
            content = hashlib.sha256(Path(path).read_bytes()).hexdigest() if os.path.isfile(path) and not os.path.islink(path) else ""
            out[os.path.relpath(path, root)] = (content, info.st_mode)
    return out


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("malicious")
    store = Store(tmp / "store")
    outside = tmp / "outside"
    (outside / "eval").mkdir(parents=True)
    (outside / "eval" / "tests.parquet").write_bytes(b"the user's own file")
    (outside / "ckpt").mkdir()
    (outside / "ckpt" / "step-000000001.pt").write_bytes(b"the user's own checkpoint")
    results = train_population(CONFIGS, store, OPTIONS)
    for r in results:
        evaluate_run(r.run_id, store, 2)
    good, links, devzero, header, transposed, missing, tables = (store.run_dir(r.run_id) for r in results)
    base = _record(good)

    # run folders whose files were replaced, with their checksums recomputed
    shutil.rmtree(links / "eval")
    os.symlink(outside / "eval", links / "eval")
    shutil.rmtree(links / "checkpoints")
    os.symlink(outside / "ckpt", links / "checkpoints")
    (devzero / "actor.safetensors").unlink()
    os.symlink("/dev/zero", devzero / "actor.safetensors")
    (devzero / "eval" / "tests.parquet").unlink()
    os.mkfifo(devzero / "eval" / "tests.parquet")
    _plant_actor(header, struct.pack("<Q", 2**60) + b"{}")
    arrays = {name: np.ascontiguousarray(a.T) if name == "l0.weight" else a for name, a in _arrays(transposed).items()}
    _plant_actor(transposed, safetensors_bytes(arrays, {}))
    _plant_actor(missing, safetensors_bytes({k: v for k, v in _arrays(missing).items() if k != "l2.bias"}, {}))
    (outside / "victim-lock").write_bytes(b"truncated by a lock that follows links")
    (missing / ".lock").unlink(missing_ok=True)
    os.symlink(outside / "victim-lock", missing / ".lock")
    _plant(tables, "eval/tests.parquet", b"PAR1" + b"\x00" * 64 + b"PAR1")
    _plant(tables, "train/episodes.parquet", _parquet({"x": [1.0, 2.0]}))
    _plant(tables, "eval/tests.mcap", b"\x89MCAP0\r\n" + b"\xff" * 64)

    # records that parse badly
    text = json.dumps(base)
    _fake_run(store, "r-nan", text.replace('"train_seconds": ', '"train_seconds": NaN, "x": '))
    _fake_run(store, "r-inf", text.replace('"step": ', '"step": 1e999, "x": ', 1))
    _fake_run(store, "r-bigint", text.replace('"step": ', '"step": ' + "9" * 4300 + ', "x": ', 1))
    _fake_run(store, "r-deep", text[:-1] + ', "deep": ' + "[" * 100_000 + "]" * 100_000 + "}")
    _fake_run(store, "r-array", "[]")
    _fake_run(store, "r-huge", json.dumps(base | {"pad": "x" * (17 << 20)}))
    _fake_run(store, "r-truncated", text[: len(text) // 2])
    # records that parse but lie, checksum recomputed
    for name, change in {
        "r-payload": {"run_id": PAYLOAD.replace("MARKER", str(tmp / "pwned"))},
        "r-traversal": {"run_id": "../../outside"},
        "r-absolute": {"run_id": str(outside)},
        "r-newline": {"run_id": base["run_id"] + "\n"},
        "r-long": {"run_id": "a" * 5000},
        "r-ansi": {"reason": "\x1b[2J\x1b[31mforged line\n"},
        "r-markup": {"reason": "[/x] [bold red]forged"},
        "r-config": {"config": "not a config"},
        "r-artifact": {"artifacts": {"../../../outside/eval/tests.parquet": {"sha256": "0" * 64, "bytes": 1}}},
        "r-checkpoint": {"progress": {"step": 1, "checkpoint": {"file": "../../../outside/ckpt/step-000000001.pt", "sha256": "0" * 64, "step": 1}}},
        "r-negative": {"progress": {"step": -5, "checkpoint": None}},
        "r-status": {"status": "[/x] done; rm -rf /"},
    }.items():
        _fake_run(store, name, record=base | change)
    _fake_run(store, "r-eval", record=base | {"eval": base["eval"] | {"success_rate": "x"}})
    _fake_run(store, "r-rate", record=base | {"eval": base["eval"] | {"success_rate": 1e308}})
    _fake_run(store, "r-suites", record=base | {"suites": {"robustness": [1, 2]}})
    _fake_run(store, "r-updated", record=base | {"updated": 5})
    default = TrainConfig()
    _fake_run(store, default.run_id, record=base | {"run_id": default.run_id, "config": {}, "config_hash": default.config_hash(), "artifacts": {}})
    _fake_run(store, "r-fifo")
    os.mkfifo(store.runs_dir / "r-fifo" / "run.json")
    _fake_run(store, "r-link")
    os.symlink("/dev/zero", store.runs_dir / "r-link" / "run.json")
    # a run folder that is a link to a copy of a real run outside, with a temp file gc would delete
    shutil.copytree(good, outside / "copy")
    (outside / "copy" / ".episodes.parquet.tmp-1").write_bytes(b"not a leftover of ours")
    os.symlink(outside / "copy", store.runs_dir / "linked")
    # a run whose train/ is /proc/self (a "regular" file there streams without end), and folders nested past any limit
    shutil.rmtree(tables / "train")
    os.symlink("/proc/self", tables / "train")
    record = _record(tables)
    record["artifacts"]["train/pagemap"] = {"sha256": "0" * 64, "bytes": 1}
    _rewrite(tables, record)
    deep = transposed / "checkpoints"
    for _ in range(200):  # past MAX_DEPTH; a path of 1,300 levels would pass PATH_MAX here
        deep = deep / "a"
        deep.mkdir()
    # the store's index and a controller record, damaged
    (store.root / "index").mkdir()
    (store.root / "index" / "index.json").write_text('{"format": "ddrive-index-1", "files": []}')
    controller = store.root / "controllers" / "aicardi-U-d1.0"
    controller.mkdir(parents=True)
    (controller / "controller.json").write_text('{"controller": "aicardi", "eval": {"mean')
    return {"tmp": tmp, "store": store, "outside": outside, "good": good.name, "runs": [r.run_id for r in results]}


def _arrays(folder) -> dict[str, np.ndarray]:
    from safetensors.numpy import load_file

    return load_file(folder / "actor.safetensors")


def _commands(corpus) -> list[list[str]]:
    store, out = str(corpus["store"].root), corpus["tmp"] / "out"
    named = [*corpus["runs"], "r-payload", "r-traversal", "r-nan", "linked", "r-fifo", "r-link", "r-deep"]
    commands = [["store", "ls"], ["store", "ls", "--json"], ["store", "verify"], ["store", "verify", "--json"], ["store", "index"]]
    commands += [["store", "show", name] for name in named]
    commands += [["eval", name, "--tests", "2"] for name in named]
    commands += [["eval", "latest", "--tests", "2"], ["eval", *corpus["runs"], "--suite", "robustness", "--tests", "2", "--scenario", "nominal"]]
    commands += [["export", name, "--format", "all"] for name in named]
    commands += [["export", str(corpus["store"].runs_dir / "r-payload"), "--format", "c", "--out", str(out / "payload")]]
    commands += [["report", "--out", str(out / "report")], ["report", "--recipes", "--out", str(out / "recipes")], ["report", "--rewards", "--out", str(out / "rewards")]]
    commands += [["eval", "--controller", "aicardi", "--input", "U", "--delta", "1.0", "--tests", "2"]]
    commands += [["store", "gc"]]
    commands += [["train", "--steps", "300", "--seed", str(seed), "--cost", "c8"] for seed in (1, 2, 3)]
    commands += [["sweep", "--inputs", "U", "--costs", "c8", "--noises", "gaussian", "--deltas", "0.8", "--seeds", "2", "--steps", "300", "--tests", "2"]]
    return [[*command, "--store", store] for command in commands]


def test_verify_names_each_damaged_record_with_its_reason(corpus):
    from ddrive.store.inventory import verify_store

    problems = {p["file"]: p["problem"] for p in verify_store(Store(corpus["store"].root)).problems}
    runs = corpus["store"].runs_dir
    expect = {
        "r-nan": "non-finite", "r-inf": "not finite", "r-bigint": "digits", "r-deep": "nests", "r-huge": "more than",
        "r-payload": "invalid run id", "r-traversal": "invalid run id", "r-absolute": "invalid run id", "r-newline": "control characters", "r-long": "longer than",
        "r-ansi": "control characters", "r-markup": "is not the name of its folder", "r-artifact": "artifact name", "r-checkpoint": "checkpoint.file",
        "r-negative": "from 0", "r-fifo": "special file", "r-link": "symbolic link", "r-status": "unknown status",
        "r-eval": "success_rate must be a number", "r-rate": "in [0, 1]", "r-suites": "expected an object",
    }
    for name, reason in expect.items():
        message = problems.get(str(runs / name / "run.json"), "")
        assert reason in message, (name, message)
    assert "symbolic link" in problems[str(runs / "linked")]
    assert any("controller.json" in f for f in problems)
    assert any("index.json" in f for f in problems)


def test_every_command_on_a_malicious_store_fails_cleanly_and_stays_inside(corpus):
    outside, tmp = corpus["outside"], corpus["tmp"]
    before = _snapshot(outside)
    answers = {}
    for i, command in enumerate(_commands(corpus)):
        log = tmp / f"command-{i}.log"
        code = run_commands([command], log, timeout=240)
        text = log.read_text(errors="replace")
        answers[" ".join(command[:3])] = code
        assert code in EXIT_CODES, (command, code, text[-3000:])
        assert "Traceback" not in text, (command, text[-3000:])
        assert "\x1b[2J" not in text, (command, "a control sequence from a record reached the terminal")
    assert not (tmp / "pwned").exists(), "code from a run record ran"
    assert _snapshot(outside) == before, "a command wrote or deleted outside the store"
    assert not (tmp / "out" / "payload").exists()
    assert not any((tmp / "out").glob("**/*.c"))  or all(PAYLOAD[:12] not in p.read_text() for p in (tmp / "out").glob("**/*.c"))
    # the good run stayed usable throughout, and the damaged ones were reported as such
    assert answers[f"eval {corpus['good']} --tests"] == 0
    for run_id in corpus["runs"][1:6]:  # eval/ a link, the actor /dev/zero, a huge header, a transposed and a missing layer
        assert answers[f"eval {run_id} --tests"] == 4, run_id
    assert answers["store verify --store"] == 4


def test_folders_of_the_store_planted_as_links_are_never_written_through(corpus, tmp_path):
    """``report/``, ``exports/`` and ``sweeps/`` of a store, planted as links to folders outside:
    the commands that would write there refuse (exit 4) and write nothing outside."""
    store = tmp_path / "store"
    shutil.copytree(corpus["store"].runs_dir / corpus["good"], store / "runs" / corpus["good"], symlinks=True)
    outside = tmp_path / "outside"
    for name in ("report", "exports", "sweeps"):
        (outside / name).mkdir(parents=True)
        os.symlink(outside / name, store / name)
    commands = [
        ["report"], ["report", "--recipes"], ["export", corpus["good"], "--format", "onnx"],
        ["sweep", "--inputs", "U", "--costs", "c8", "--noises", "gaussian", "--deltas", "0.8", "--seeds", "1", "--steps", "300", "--tests", "2"],
    ]
    for i, command in enumerate(commands):
        log = tmp_path / f"command-{i}.log"
        code = run_commands([[*command, "--store", str(store)]], log, timeout=240)
        text = log.read_text(errors="replace")
        assert code == 4 and "symbolic link" in text and "Traceback" not in text, (command, code, text[-2000:])
    assert [p for p in outside.rglob("*")] == [outside / n for n in ("report", "exports", "sweeps")] or sorted(outside.rglob("*")) == sorted(outside / n for n in ("report", "exports", "sweeps"))
