"""Whether the native engine can run here; its kernel is built into a temporary cache for the tests."""

import atexit
import os
import shutil
import tempfile

import pytest

if "DDRIVE_NATIVE_CACHE" not in os.environ:
    os.environ["DDRIVE_NATIVE_CACHE"] = tempfile.mkdtemp(prefix="ddrive-native-")
    atexit.register(shutil.rmtree, os.environ["DDRIVE_NATIVE_CACHE"], ignore_errors=True)


def _why_not() -> str | None:
    from ddrive.ddpg.native import NativeEngineError, library

    try:
        library()
    except NativeEngineError as error:
        return str(error)
    return None


WHY_NOT = _why_not()
requires_native = pytest.mark.skipif(WHY_NOT is not None, reason=f"native engine unavailable: {WHY_NOT}")
ENGINES = ["torch", pytest.param("native", marks=requires_native)]
