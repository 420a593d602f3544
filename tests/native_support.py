"""Whether the native engine can run here; its kernel is built into a temporary cache for the tests."""

import atexit
import os
import shutil
import tempfile

import pytest

from ddrive.ddpg.native import unavailable_reason

if "DDRIVE_NATIVE_CACHE" not in os.environ:
    os.environ["DDRIVE_NATIVE_CACHE"] = tempfile.mkdtemp(prefix="ddrive-native-")
    atexit.register(shutil.rmtree, os.environ["DDRIVE_NATIVE_CACHE"], ignore_errors=True)

WHY_NOT = unavailable_reason()
requires_native = pytest.mark.skipif(WHY_NOT is not None, reason=f"native engine unavailable: {WHY_NOT}")
ENGINES = ["torch", pytest.param("native", marks=requires_native)]
