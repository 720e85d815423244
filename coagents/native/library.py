"""Build and load the fused CPU kernels of ``kernels.c``.

The kernels are plain C (no torch headers), compiled on first use with the
system's C compiler (``$CC``, else ``cc``) into a per-user cache and loaded
with :mod:`ctypes`; a compile takes about a second. The cached library is
keyed by a hash of the source, the compiler's version, the flags and the
CPU's feature flags (``-march=native``), so a home directory shared by
machines with different CPUs (a cluster) gets one library per kind of CPU.
It is written to a temporary file and renamed into place, so processes that
start together (a multirun) never load a half-written library.

Environment:
    ``COAGENTS_NATIVE=0``: never build or use the kernels (units fall back to
    their eager torch code).
    ``COAGENTS_NATIVE_CACHE``: the cache directory (default
    ``$XDG_CACHE_HOME/coagents`` or ``~/.cache/coagents``).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

SOURCE = Path(__file__).with_name("kernels.c")
# -ffp-contract=off: no fused multiply-adds, so that each elementwise update
# rounds exactly as the eager torch operations it replaces.
FLAGS = ["-O3", "-std=gnu11", "-ffp-contract=off", "-fPIC", "-shared"]
# tried in order: the best build the compiler accepts (not every compiler
# knows -march=native or has OpenMP)
VARIANTS = (
    ["-march=native", "-mprefer-vector-width=512", "-fopenmp"],
    ["-march=native", "-fopenmp"],
    ["-fopenmp"],
    ["-march=native"],
    [],
)

_i64, _ptr, _int = ctypes.c_int64, ctypes.c_void_p, ctypes.c_int
# argument types of each kernel, in order (see kernels.c)
SIGNATURES = {
    "qlambda_step": [_int]
    + [_i64] * 4
    + [_ptr] * 7
    + [_int]
    + [_ptr] * 4
    + [_i64, _int]
    + [_ptr] * 6,
    "qlambda_learn": [_i64] * 4 + [_ptr] * 10 + [_int, _int] + [_ptr] * 7,
    "linear_value": [_i64] * 2 + [_ptr] * 3,
    "td_critic_learn": [_i64] * 2 + [_ptr] * 9 + [_int, _ptr, _int, _ptr, _ptr, _ptr],
    "bernoulli_act": [_i64] * 3 + [_ptr] * 5,
    "bernoulli_learn": [_i64] * 3 + [_ptr] * 12,
    "uniform_fill": [ctypes.c_uint64, ctypes.c_uint64, _i64, _ptr],
    "copy_input": [_i64, _i64, _ptr, _int, _ptr, _i64],
}

_library: ctypes.CDLL | None = None
_failure: str | None = None


def disabled() -> bool:
    """``COAGENTS_NATIVE=0`` (or ``false``/``no``/``off``) turns the kernels off."""
    return os.environ.get("COAGENTS_NATIVE", "1").strip().lower() in ("0", "false", "no", "off")


def cache_dir() -> Path:
    explicit = os.environ.get("COAGENTS_NATIVE_CACHE")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "coagents"


def _compiler() -> str | None:
    return shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")


def _cpu_fingerprint() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith(("flags", "Features"))), "")
    except OSError:
        flags = ""
    return f"{platform.machine()} {flags}"


def _build(compiler: str) -> Path:
    version = subprocess.run(
        [compiler, "--version"], capture_output=True, text=True, check=False
    ).stdout
    source = SOURCE.read_bytes()
    for variant in VARIANTS:
        flags = FLAGS + variant
        key = hashlib.sha256(
            source + version.encode() + " ".join(flags).encode() + _cpu_fingerprint().encode()
        ).hexdigest()[:16]
        target = cache_dir() / f"kernels-{key}.so"
        if target.exists():
            return target
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
        os.close(fd)
        result = subprocess.run(
            [compiler, *flags, str(SOURCE), "-o", tmp, "-lm"], capture_output=True, text=True
        )
        if result.returncode == 0:
            os.replace(tmp, target)  # atomic: concurrent builders all end with a whole file
            return target
        os.unlink(tmp)
        error = result.stderr.strip()
    raise RuntimeError(f"compiling {SOURCE.name} with {compiler} failed:\n{error}")


def library() -> ctypes.CDLL | None:
    """The loaded kernels, building them on first use; ``None`` if unavailable."""
    global _library, _failure
    if _library is not None or _failure is not None or disabled():
        return _library
    compiler = _compiler()
    try:
        if compiler is None:
            raise RuntimeError("no C compiler found (set $CC, or install gcc)")
        lib = ctypes.CDLL(str(_build(compiler)))
        for name, argtypes in SIGNATURES.items():
            fn = getattr(lib, name)
            fn.argtypes, fn.restype = argtypes, None
        _library = lib
    except (OSError, RuntimeError) as exc:
        _failure = str(exc)
        warnings.warn(
            f"coagents: native kernels unavailable, using the (slower) torch code: {exc}",
            RuntimeWarning,
            stacklevel=2,
        )
    return _library


def unavailable_reason() -> str | None:
    """Why :func:`library` returned ``None`` (``None`` when it did not)."""
    if disabled():
        return "COAGENTS_NATIVE=0 is set"
    library()
    return _failure
