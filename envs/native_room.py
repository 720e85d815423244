"""The C step of :class:`envs.batched_room.BatchedLidarRoom` (``backend="native"``).

``envs/room.c`` does, in one call for all rooms, what the torch step does
between the noise draw and the autoreset, with the same floats
(bit-identical: ``tests/test_envs_native.py``); the random draws stay with
the torch generator, so a run has the same random stream on either
backend. It is built with the network kernels' builder
(:func:`coagents.native.library.build`: compiled on first use, cached,
``COAGENTS_NATIVE=0`` turns it off) and loaded with :mod:`ctypes`.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
import torch

from envs.room_config import DT, GOAL_RADIUS, N_ACTUATORS, N_RAYS, ROOM_SIZE

SOURCE = Path(__file__).with_name("room.c")
BACKENDS = ("auto", "native", "torch")
_i64, _ptr, _f = ctypes.c_int64, ctypes.c_void_p, ctypes.c_float

#: action dtypes the C step reads as they are (others are converted to float32 first)
ACTION_CODES = {
    torch.bool: 0,
    torch.uint8: 1,
    torch.int8: 2,
    torch.int64: 3,
    torch.float32: 4,
    torch.float64: 5,
}


class Room(ctypes.Structure):
    """``room_t`` (room.c)."""

    _fields_ = [(k, _i64) for k in ("n", "modified", "per_actuator", "zero_terminal", "max_steps")]
    _fields_ += [(k, _f) for k in ("gamma", "scale")]
    _fields_ += [("goal", _f * 2), ("q", _f * 2), ("goal_r2", _f), ("room", _f), ("dt", _f)]
    _fields_ += [("disp", (_f * 2) * N_ACTUATORS), ("vel", (_f * 2) * N_ACTUATORS)]
    _fields_ += [("walls", (_f * N_RAYS) * 2), ("inv", (_f * N_RAYS) * 2)]


_library: ctypes.CDLL | None = None
_failure: str | None = None


def library() -> ctypes.CDLL | None:
    """The room step's library (built on first use), or ``None`` with :func:`failure` set."""
    global _library, _failure
    if _library is not None or _failure is not None:
        return _library
    try:
        from coagents.native.library import build

        lib = build("room", [SOURCE])
        lib.room_step.argtypes = [_ptr, _ptr, _i64, _i64] + [_ptr] * 12
        lib.room_step.restype = _i64
        lib.room_restart.argtypes = [_ptr, _ptr, _i64, _ptr, _i64, _ptr, _ptr, _ptr, _ptr]
        lib.room_restart.restype = _i64
        lib.room_struct_size.argtypes, lib.room_struct_size.restype = [], _i64
        if lib.room_struct_size() != ctypes.sizeof(Room):
            raise RuntimeError("room.c's room_t and its ctypes mirror differ in size")
        _library = lib
    except (OSError, RuntimeError, ImportError) as error:
        _failure = str(error)
    return _library


def failure() -> str | None:
    """Why :func:`library` returned ``None``."""
    library()
    return _failure


def _floats(array) -> list[float]:
    return [float(v) for v in np.asarray(array, dtype=np.float32).ravel()]


class NativeStep:
    """The constants of one batch of rooms in a ``room_t``, and the C calls."""

    def __init__(self, env) -> None:
        lib = library()
        if lib is None:
            raise RuntimeError(f"the C room step is unavailable: {failure()}")
        self.lib = lib
        cfg = env.config
        room = Room(n=env.num_envs, modified=int(cfg.modified))
        room.per_actuator = int(cfg.noise_mode == "actuator")
        room.zero_terminal = int(cfg.terminal_potential == "zero")
        room.max_steps = env.max_episode_steps or 0
        room.gamma, room.scale = cfg.gamma, cfg.shaping_scale  # float32, as torch's scalars
        goal, q = env._points.tolist()
        room.goal[:], room.q[:] = goal, q
        room.goal_r2, room.room, room.dt = GOAL_RADIUS * GOAL_RADIUS, ROOM_SIZE, DT
        for j, (d, v) in enumerate(zip(env._displacement.tolist(), env._velocity.tolist(),
                                       strict=True)):  # fmt: skip
            room.disp[j][:], room.vel[j][:] = d, v
        for axis in range(2):
            room.walls[axis][:] = _floats(env._walls[axis])
            room.inv[axis][:] = _floats(env._inverse[axis])
        self.room = room
        self.address = ctypes.addressof(room)

    def __reduce_ex__(self, protocol):
        """Refused by name: a copied ``room_t`` would be stepped at the original's address,
        and the library's function pointers cannot be copied (a copied room builds its own:
        ``BatchedLidarRoom.__setstate__``)."""
        raise TypeError(
            "a NativeStep cannot be copied or pickled (it holds C pointers); copy its "
            "BatchedLidarRoom instead: the copy builds a C step of its own"
        )

    def step(self, actions, validate, scale, frozen, pos, d2s, steps, obs, reals, flags) -> int:
        """One step; ``reals`` (reward, speed, moved): float32 ``[N]`` tensors, ``flags``
        (terminated, truncated, done): bool ``[N]`` tensors, all contiguous, written by
        the step; returns room_step's count."""
        (reward, speed, moved), (terminated, truncated, done) = reals, flags
        return self.lib.room_step(
            self.address, actions.data_ptr(), ACTION_CODES[actions.dtype], int(validate),
            None if scale is None else scale.data_ptr(),
            None if frozen is None else frozen.data_ptr(),
            pos.data_ptr(), d2s.data_ptr(), steps.data_ptr(), obs.data_ptr(), reward.data_ptr(),
            terminated.data_ptr(), truncated.data_ptr(), speed.data_ptr(), moved.data_ptr(),
            done.data_ptr(),
        )  # fmt: skip

    def restart(self, env, mask: torch.Tensor, count: int, obs: torch.Tensor | None) -> None:
        """Restart the ``count`` rooms in ``mask`` as ``env._reset_rooms`` does (same draws)."""
        mask = mask.contiguous()
        placed = 0
        while placed < count:  # the rejection loop of _sample_starts
            need = count - placed
            cand = torch.rand(
                (need + need // 16 + 8, 2),
                generator=env.generator,
                dtype=torch.float32,
                device="cpu",  # (not a default device the caller may have set)
            ).mul_(ROOM_SIZE)
            placed += self.lib.room_restart(
                self.address, mask.data_ptr(), placed, cand.data_ptr(), cand.shape[0],
                env._pos.data_ptr(), env._d2s.data_ptr(), env._steps.data_ptr(),
                None if obs is None else obs.data_ptr(),
            )  # fmt: skip
