"""Building the native engine's C files, and choosing the kernel's vector path for this CPU.

One C source, three vector paths (``simd.h``): ``avx512``, ``avx2`` (with FMA) and
``generic`` (plain C, for any CPU, ARM64 included). The fastest one this CPU can run is
chosen at run time (``cpu_paths.c`` probes it); ``DDRIVE_NATIVE_ISA=avx512|avx2|generic``
forces one. The three round alike, lane by lane and in the same sums, so they compute the
same bits: a run of the native engine is the same run whichever path trained it, and its run
id does not name the path.

Each file is compiled with the system's C compiler into a cache folder: the first of
``$DDRIVE_NATIVE_CACHE``, ``$XDG_CACHE_HOME/ddrive`` and ``~/.cache/ddrive``. It is compiled
once per source, flags and compiler, and written atomically, so concurrent sweeps may build
it at once.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

from ddrive.errors import ConfigError

HERE = Path(__file__).parent
LAYOUT_HEADER = HERE / "layout.h"
"""The C side of the struct layout check (``ddrive.learn.native.structs``)."""
PROBE = HERE / "cpu_paths.c"
BASE_FLAGS = ("-O3", "-ffp-contract=off", "-fPIC", "-shared")
ISAS = ("avx512", "avx2", "generic")
"""The vector paths, fastest first."""
ISA_VARIABLE = "DDRIVE_NATIVE_ISA"

_FMA, _AVX2, _AVX512 = 1, 2, 4  # the bits of cpu_paths.c


class NativeEngineError(ConfigError):
    """The native engine cannot run here (no C compiler, a failed build, a path this CPU lacks,
    a struct that C and Python lay out differently)."""


def cache_dir() -> Path:
    if os.environ.get("DDRIVE_NATIVE_CACHE"):
        return Path(os.environ["DDRIVE_NATIVE_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ddrive"


def isa_flags(isa: str) -> tuple[str, ...]:
    """The instruction-set flags of a path. The generic path is plain C; on x86-64 it may
    use the CPU's FMA instructions (every x86 CPU since 2013 has them) rather than the C
    library's slow software ``fmaf``; the result is the same either way."""
    if isa == "avx512":
        return ("-mavx512f", "-mfma")
    if isa == "avx2":
        return ("-mavx2", "-mfma")
    return ("-mfma",) if _cpu_bits() & _FMA else ()


def runnable_isas() -> tuple[str, ...]:
    """The paths this CPU can run, fastest first (``generic`` always)."""
    bits = _cpu_bits()
    return tuple(isa for isa, bit in (("avx512", _AVX512), ("avx2", _AVX2)) if bits & bit) + ("generic",)


def selected_isa() -> str:
    """The path the engine uses: ``$DDRIVE_NATIVE_ISA`` if set, else the fastest this CPU runs."""
    forced = os.environ.get(ISA_VARIABLE, "").strip().lower()
    if not forced:
        return runnable_isas()[0]
    if forced not in ISAS:
        raise NativeEngineError(f"{ISA_VARIABLE}={forced!r} is not a path of the native engine; use one of {', '.join(ISAS)}, or leave it unset")
    if forced not in runnable_isas():
        raise NativeEngineError(f"{ISA_VARIABLE}={forced}: this CPU cannot run the {forced} path; it runs {', '.join(runnable_isas())}")
    return forced


@functools.cache
def _cpu_bits() -> int:
    """What cpu_paths.c reports of this CPU (0 off x86)."""
    if platform.machine().lower() not in ("x86_64", "amd64", "i386", "i686"):
        return 0
    probe = build_and_load(PROBE.stem, (PROBE,), ())
    probe.ddrive_cpu_paths.restype = ctypes.c_int
    return int(probe.ddrive_cpu_paths())


def compiler() -> str:
    """The C compiler: ``$CC``, else cc or gcc."""
    found = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not found or not shutil.which(found):
        raise NativeEngineError("the native engine needs a C compiler (cc or gcc, or $CC) to build its kernel once; use --engine torch")
    return found


def cached_path(compiler: str, name: str, sources: tuple[Path, ...], flags: tuple[str, ...]) -> Path:
    """The cache file of ``sources`` built with this compiler and these flags."""
    version = subprocess.run([compiler, "--version"], capture_output=True, text=True, check=False).stdout.splitlines()[:1]
    digest = hashlib.sha256(b"".join(s.read_bytes() for s in sources) + repr((BASE_FLAGS, flags, version)).encode()).hexdigest()[:16]
    return cache_dir() / f"{name}-{digest}.so"


def build_and_load(name: str, sources: tuple[Path, ...], flags: tuple[str, ...]) -> ctypes.CDLL:
    """The shared library built from ``sources`` (the first is compiled, the others are the
    headers it includes), from the cache or built now."""
    cc = compiler()
    path = cached_path(cc, name, sources, flags)
    if not path.is_file():
        _build(cc, path, sources[0], flags)
    try:
        return ctypes.CDLL(str(path))
    except OSError:  # a damaged cache file: build it again
        _build(cc, path, sources[0], flags)
        return ctypes.CDLL(str(path))


def _build(cc: str, path: Path, source: Path, flags: tuple[str, ...]) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, temp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(handle)
    except OSError as error:
        raise NativeEngineError(f"cannot write the native kernel to {path.parent}: {error.strerror}; set DDRIVE_NATIVE_CACHE") from error
    try:
        done = subprocess.run([cc, *BASE_FLAGS, *flags, "-o", temp, str(source), "-lm"], capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise NativeEngineError(f"building the native kernel with {cc} failed: {done.stderr.strip()[:500]}")
        os.replace(temp, path)
    finally:
        Path(temp).unlink(missing_ok=True)
