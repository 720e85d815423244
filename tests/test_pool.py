"""The kernels' thread pool (coagents/native/pool.c): the order in which trials are claimed.

Each trial is done whole by one thread, so the order never changes a result
(tests/test_native.py holds 1, 2 and 3 threads to each other); it is chosen
for the caches: the calling thread claims from one end of a circle of the
trials and the workers from the other, and each call starts where the last
one ended with both directions reversed, so every thread first revisits the
trials it did last (one thread alone goes forward and back). These tests
drive ``parallel`` with a Python callback that records who did which trial.
The first checks that the kernels build wherever a compiler is found (the
native tests skip where they do not).
"""

from __future__ import annotations

import ctypes
import importlib
import threading
import time

import pytest

from coagents import native

native_library = importlib.import_module("coagents.native.library")

RANGE_FN = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64)
BIG_WORK = 1 << 30  # enough float updates per call for the pool's workers to take part


def test_the_kernels_build_wherever_a_compiler_is_found():
    # (else every native test would skip as "no C compiler" and a broken build pass unseen)
    if native_library.disabled() or native_library._compiler() is None:
        pytest.skip("native kernels disabled, or no C compiler here")
    assert native.library() is not None, native_library.unavailable_reason()


needs_kernels = pytest.mark.skipif(native.library() is None, reason="no C compiler")


def _shared(call: list[tuple[bool, int]]) -> bool:
    """Whether both the calling thread and a worker did trials of ``call``."""
    return len({by_caller for by_caller, _ in call}) == 2


def _calls(
    n: int,
    threads: int,
    count: int,
    pause: float = 0.001,
    wait_for_workers: float = 0.0,
    shared_wanted: int = 0,
    most: int = 10_000,
) -> list[list[tuple[bool, int]]]:
    """``count`` calls of ``parallel`` over ``n`` trials, and more (``most`` in all)
    until ``shared_wanted`` of them were shared with a worker: per call, in claim
    order, (done by the calling thread, trial). Each trial takes ``pause`` seconds,
    and the caller's first trial of a call up to ``wait_for_workers`` more, until a
    worker has claimed one (on a busy machine a worker may otherwise not run for
    many calls).

    While the pool backs off (pool.c keeps score: after workers that cost more
    than they saved it runs up to 4,096 calls on the calling thread alone, and an
    earlier test in this process on a busy machine can have set that going), a
    call takes no pause: it is still recorded and its order checked, but nothing
    is there to share, so it need not wait."""
    lib = native.library()
    parallel = lib.parallel
    parallel.argtypes = [ctypes.c_int64, ctypes.c_int64, ctypes.c_int, RANGE_FN, ctypes.c_void_p]
    parallel.restype = None
    lib.pool_backoff.argtypes = [ctypes.c_void_p]
    lib.pool_backoff.restype = ctypes.c_int64
    caller = threading.get_ident()
    lock = threading.Lock()
    calls: list[list[tuple[bool, int]]] = []
    waits = {"pause": pause, "for_workers": wait_for_workers}

    def record(args, b0, b1):
        mine = threading.get_ident() == caller
        with lock:
            first = mine and not any(by_caller for by_caller, _ in calls[-1])
            calls[-1].extend((mine, b) for b in range(b0, b1))
        if waits["pause"]:
            time.sleep(waits["pause"])  # (a trial's work, without the GIL: workers get theirs)
        deadline = time.monotonic() + waits["for_workers"]
        while first and time.monotonic() < deadline:
            with lock:
                if not all(by_caller for by_caller, _ in calls[-1]):
                    break
            time.sleep(0.0005)

    callback = RANGE_FN(record)
    while len(calls) < count or (sum(map(_shared, calls)) < shared_wanted and len(calls) < most):
        backing_off = lib.pool_backoff(None) > 0
        waits["pause"] = 0.0 if backing_off else pause
        waits["for_workers"] = 0.0 if backing_off else wait_for_workers
        calls.append([])
        parallel(n, BIG_WORK, threads, callback, None)
    return calls


def _arc(trials: list[int], n: int) -> int | None:
    """The direction (+1 or -1) in which ``trials`` step around the circle of ``n``,
    or None if they do not (0 or 1 trial: +1)."""
    if len(trials) < 2:
        return 1
    step = (trials[1] - trials[0]) % n
    direction = 1 if step == 1 else -1 if step == n - 1 else None
    if direction is None:
        return None
    ok = all((b - a) % n == direction % n for a, b in zip(trials, trials[1:], strict=False))
    return direction if ok else None


@needs_kernels
def test_one_thread_goes_forward_and_back():
    n = 13
    calls = _calls(n, 1, 4)
    orders = [[b for _, b in call] for call in calls]
    assert all(by_caller for call in calls for by_caller, _ in call)
    # each call goes once round the circle (from wherever an earlier call of 13 trials in
    # this process left the order: 0 when none did), and the next begins with the trial
    # it ended with, the other way round
    assert all(sorted(order) == list(range(n)) and _arc(order, n) for order in orders)
    assert all(later == earlier[::-1] for earlier, later in zip(orders, orders[1:], strict=False))


@needs_kernels
def test_the_caller_and_the_workers_claim_from_the_two_ends_and_start_where_they_ended():
    n = 11
    # (waits for a worker, and calls on until some calls are shared, so that a busy
    # machine, or a back-off an earlier test set going, still gives shared calls)
    calls = _calls(n, 2, 60, wait_for_workers=0.05, shared_wanted=3)
    shared, previous_last, previous_direction = 0, None, None
    for call in calls:
        assert sorted(b for _, b in call) == list(range(n))  # every trial once
        mine = [b for by_caller, b in call if by_caller]
        theirs = [b for by_caller, b in call if not by_caller]
        # the caller goes one way round from the start, the workers the other way
        direction = _arc(mine, n) if len(mine) > 1 else None
        if len(theirs) > 1:
            assert _arc(theirs, n) is not None, theirs
            direction = direction or -_arc(theirs, n)
            assert _arc(theirs, n) == -direction, (mine, theirs)
        if _shared(call):
            shared += 1
            assert theirs[0] == (mine[0] - (direction or 1)) % n or direction is None, (
                mine,
                theirs,
            )
        # each call starts with the caller's last trial, the other way round
        if mine and previous_last is not None:
            assert mine[0] == previous_last, (previous_last, mine)
            if direction is not None and previous_direction is not None:
                assert direction == -previous_direction
        previous_last = mine[-1] if mine else None
        previous_direction = direction
    assert shared >= 3  # the workers took part in some calls


@needs_kernels
def test_more_trials_than_the_two_ended_counts_hold_are_each_done_once():
    n = 70_000  # (beyond 65,535 the pool claims from one shared counter, in index order)
    for call in _calls(n, 2, 2, pause=0.0):
        assert sorted(b for _, b in call) == list(range(n))
