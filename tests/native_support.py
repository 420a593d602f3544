"""Whether the native engine can run here, and which of its vector paths; its kernels are built
into a temporary cache for the tests."""

import atexit
import os
import shutil
import tempfile

import pytest

from ddrive.learn import native
from ddrive.learn.native import unavailable_reason

if "DDRIVE_NATIVE_CACHE" not in os.environ:
    os.environ["DDRIVE_NATIVE_CACHE"] = tempfile.mkdtemp(prefix="ddrive-native-")
    atexit.register(shutil.rmtree, os.environ["DDRIVE_NATIVE_CACHE"], ignore_errors=True)

WHY_NOT = unavailable_reason()
requires_native = pytest.mark.skipif(WHY_NOT is not None, reason=f"native engine unavailable: {WHY_NOT}")
ENGINES = ["torch", pytest.param("native", marks=requires_native)]

RUNNABLE_ISAS = native.runnable_isas() if WHY_NOT is None else ()


def isa_params() -> list:
    """Every vector path, skipped where this CPU (or the missing compiler) cannot run it."""
    return [
        pytest.param(isa, id=isa, marks=pytest.mark.skipif(isa not in RUNNABLE_ISAS, reason=f"this machine cannot run the {isa} path: {WHY_NOT or 'the CPU lacks it'}"))
        for isa in native.ISAS
    ]


def use_isa(monkeypatch, isa: str) -> None:
    """Force one vector path for the rest of a test."""
    monkeypatch.setenv(native.ISA_VARIABLE, isa)
