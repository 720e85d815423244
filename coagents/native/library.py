"""Build and load fused CPU kernels: plain C, compiled on first use, loaded with ``ctypes``.

The kernels are plain C (no torch headers), compiled on first use with the
system's C compiler (``$CC``, else ``cc``) into a per-user cache and loaded
with :mod:`ctypes`; a compile takes about a second. A cached library is
keyed by a hash of its sources, the compiler's version, the flags and the
CPU's feature flags (``-march=native``), so a home directory shared by
machines with different CPUs (a cluster) gets one library per kind of CPU.
It is written to a temporary file and renamed into place, so processes that
start together (a multirun) never load a half-written library.

Two libraries are built this way: the network's kernels (the ``*.c`` files
next to this module, :func:`library`) and the LIDAR room's step
(``envs/room.c``, through :func:`build`).

Environment:
    ``COAGENTS_NATIVE=0``: never build or use the kernels (units fall back to
    their eager torch code, the rooms to their torch step).
    ``COAGENTS_NATIVE_CACHE``: the cache directory (default
    ``$XDG_CACHE_HOME/coagents`` or ``~/.cache/coagents``).
    ``COAGENTS_NATIVE_MARCH``: build for this ``-march`` target instead of
    the machine's own (``native``); see :func:`_variants`.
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
from collections.abc import Sequence
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCES = tuple(sorted(HERE.glob("*.c")))
HEADERS = tuple(sorted(HERE.glob("*.h")))
# -ffp-contract=off: no fused multiply-adds, so that each elementwise update
# rounds exactly as the eager torch operations it replaces. -fno-trapping-math:
# nothing here reads the floating-point exception flags, and without it GCC
# keeps a comparison-and-select (the sigmoid's clamp) as a branch, so the loop
# around it is not vectorised; it changes no value (rounding, signed zeros,
# NaNs and infinities keep their IEEE rules).
FLAGS = [
    "-O3",
    "-std=gnu11",
    "-ffp-contract=off",
    "-fno-trapping-math",
    "-fPIC",
    "-shared",
    "-pthread",
]
# tried in order: the best build the compiler accepts (not every compiler
# knows -march=native)
VARIANTS = (["-march=native", "-mprefer-vector-width=512"], ["-march=native"], [])


def _variants() -> tuple[list[str], ...]:
    """The builds to try: ``VARIANTS``, or only ``-march=$COAGENTS_NATIVE_MARCH`` when set.

    An explicit target (``x86-64`` for the plain loops, ``x86-64-v3`` for
    AVX2) is for comparing the kernels' vector paths, which must all give the
    same bits (tests/test_native.py), or for a cluster whose nodes must run
    the same instructions; it is built as asked or not at all.
    """
    march = os.environ.get("COAGENTS_NATIVE_MARCH", "").strip()
    if not march:
        return VARIANTS
    if not all(c.isalnum() or c in "-_.+" for c in march):
        raise RuntimeError(
            f"COAGENTS_NATIVE_MARCH={march!r}: expected a -march target such as native, "
            "x86-64 or x86-64-v3"
        )
    return ([f"-march={march}"],)


_i64, _ptr, _int = ctypes.c_int64, ctypes.c_void_p, ctypes.c_int
# argument types of the functions called from Python (the ops of a plan are
# called through their addresses by run_plan; see fused.py)
SIGNATURES = {
    "run_plan": ([_ptr, _i64, _ptr, _i64, _i64, _int], None),
    "any_set": ([_ptr, _i64], _int),
    "uniform_fill": ([ctypes.c_uint64, ctypes.c_uint64, _i64, _ptr], None),
    "stream_pass": ([_ptr, _i64, _i64, _int], None),
    "struct_size": ([ctypes.c_char_p], _i64),
    "pool_workers": ([], _i64),
    "pool_backoff": ([_ptr], _i64),
    "vector_paths": ([], ctypes.c_char_p),
}
#: the ops, by the symbol of their C function
OPS = (
    "noise_act",
    "basis_act",
    "mux_act",
    "gate_learn",
    "copy_out",
    "qlambda_act",
    "qlambda_learn",
    "critic_act",
    "critic_learn",
    "bernoulli_act",
    "bernoulli_learn",
)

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


def _compile(compiler: str, name: str, sources: Sequence[Path], headers: Sequence[Path]) -> Path:
    version = subprocess.run(
        [compiler, "--version"], capture_output=True, text=True, check=False
    ).stdout
    text = b"".join(p.name.encode() + p.read_bytes() for p in (*sources, *headers))
    error = ""
    for variant in _variants():
        flags = FLAGS + variant
        key = hashlib.sha256(
            text + version.encode() + " ".join(flags).encode() + _cpu_fingerprint().encode()
        ).hexdigest()[:16]
        target = cache_dir() / f"{name}-{key}.so"
        if target.exists():
            return target
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
        os.close(fd)
        command = [compiler, *flags, *map(str, sources), "-o", tmp, "-lm"]
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode == 0:
            os.replace(tmp, target)  # atomic: concurrent builders all end with a whole file
            return target
        os.unlink(tmp)
        error = result.stderr.strip()
    names = ", ".join(p.name for p in sources)
    raise RuntimeError(f"compiling {names} with {compiler} failed:\n{error}")


def build(name: str, sources: Sequence[Path], headers: Sequence[Path] = ()) -> ctypes.CDLL:
    """Compile ``sources`` (cached) and load the library; raises ``RuntimeError``/``OSError``.

    For callers other than :func:`library` (the LIDAR room's step): they
    declare the argument types themselves and fall back to torch code when
    this raises or :func:`disabled` is true.
    """
    if disabled():
        raise RuntimeError("COAGENTS_NATIVE=0 is set")
    compiler = _compiler()
    if compiler is None:
        raise RuntimeError("no C compiler found (set $CC, or install gcc)")
    return ctypes.CDLL(str(_compile(compiler, name, sources, headers)))


def library() -> ctypes.CDLL | None:
    """The network's kernels, built on first use; ``None`` if unavailable."""
    global _library, _failure
    if _library is not None or _failure is not None or disabled():
        return _library
    try:
        lib = build("kernels", SOURCES, HEADERS)
        for name, (argtypes, restype) in SIGNATURES.items():
            fn = getattr(lib, name)
            fn.argtypes, fn.restype = argtypes, restype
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
