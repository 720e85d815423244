"""One interface over batched environments for the trainer: torch tensors in and out.

:func:`make_vector_env` builds ``num_envs`` copies of a Gymnasium environment,
one per trial:

- ids whose ``vector_entry_point`` is one of this project's torch envs (the
  LIDAR rooms, :mod:`envs`) use it: a batched torch implementation on the
  requested device;
- any other id is vectorised with Gymnasium's ``SyncVectorEnv`` (also those
  with a numpy ``vector_entry_point`` such as CartPole's, whose autoreset and
  state handling differ).

Both run with ``AutoresetMode.SAME_STEP``: when a copy's episode ends, the
observation returned for it already starts the next episode, which is what the
learner protocol expects (:mod:`coagents.learner`), and the last observation
of the ended episode is in ``info["final_obs"]``, which a learner needs to
bootstrap from where the episode was truncated. :class:`TorchVectorEnv`
converts numpy results to tensors on the device and actions back, and gives
``info["final_obs"]`` the same form for both kinds of env: one ``[B, ...]``
tensor of the observations' dtype.

A vector env built elsewhere (``gym.make_vec``, ``SyncVectorEnv``,
``AsyncVectorEnv``, a numpy ``vector_entry_point``) may be wrapped too, if it
runs with ``SAME_STEP``; any other autoreset mode is refused when wrapped
(Gymnasium's default, ``NEXT_STEP``, spends a step on each reset, whose zero
reward a learner would take for a real transition). An env is stepped on
torch tensors as they are only where its ``metadata["torch_tensors"]`` is
``True`` (this project's batched rooms); any other is given numpy actions.

Observations keep the meaning of their space's spec (:mod:`coagents.spaces`):
``Box`` ones are float32; ``Discrete(n, start)`` ones are int64 indices in
``[0, n)`` (the value minus ``start``), ``MultiBinary`` ones int64 0/1.
``Discrete(n, start)`` (and ``MultiDiscrete``) actions are the learner's index
plus ``start``; a numpy env's ``Box`` action comes in its space's dtype.

``Box`` actions reach the env clipped to the space's bounds, from any learner,
a torch env's too (:mod:`coagents.spaces`: the rule, and the warning a learner
gets at setup whose declared bounds are wider). Env-side clipping is what
Stable-Baselines3 does with a Gaussian policy's samples; without it a stock
env sees actions outside its space (MountainCarContinuous-v0 then charges
``0.1 a^2`` for the unclipped ``a``; Pendulum-v1 clips them itself; a custom env
may assert ``action_space.contains``). The learner's own output, and so what it
learns from and what a checkpoint holds, is left as it was.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

import envs  # noqa: F401  (registers the LIDAR rooms)


def _inward(bound: torch.Tensor, dtype: torch.dtype, side: float) -> torch.Tensor:
    """A float64 ``bound`` in ``dtype``, rounded towards the inside of the space (``side``
    ``+1`` for a lower bound, ``-1`` for an upper), so that a clipped value lies within
    the space's own bound (float32's nearest 0.1 lies above float64's)."""
    cast = bound.to(dtype)
    out = (cast.double() - bound) * side < 0
    return torch.where(out, torch.nextafter(cast, torch.full_like(cast, side * math.inf)), cast)


def check_env_id(env_id: str, key: str = "env.id") -> gym.envs.registration.EnvSpec:
    """The registered spec of ``env_id``, or a ``ValueError`` naming ``key``."""
    try:
        return gym.spec(env_id)
    except gym.error.Error as error:
        raise ValueError(f"{key}: unknown Gymnasium environment id {env_id!r} ({error})") from None


class TorchVectorEnv:
    """A vector env whose ``step``/``reset`` take and return torch tensors.

    Attributes:
        num_envs: the number of copies ``B`` (one per trial).
        single_observation_space, single_action_space: spaces of one copy.
        batched: whether the env is a native torch implementation.
    """

    def __init__(self, env: gym.vector.VectorEnv, device: torch.device) -> None:
        check_autoreset(env)
        self.env = env
        self.device = device
        self._on_cpu = torch.device(device).type == "cpu"  # (is_cpu: cheaper than a device)
        self.num_envs = env.num_envs
        self.single_observation_space = obs_space = env.single_observation_space
        self.single_action_space = act_space = env.single_action_space
        self.batched = takes_tensors(env)
        self.discrete_action = isinstance(act_space, spaces.Discrete)
        self.box_action = isinstance(act_space, spaces.Box)
        self._action_start = _start(act_space)  # (what to add to a learner's index)
        if isinstance(self._action_start, torch.Tensor):
            self._action_start = self._action_start.to(device)
        # a Box action in its space's dtype (numpy envs; an integer Box: rounded), and then
        # in its bounds (module docs; a float32 bound cast to float64 may lie just outside
        # the space's); a torch env's bounds as tensors, per action dtype, when first used
        self._box_dtype = np.dtype(act_space.dtype) if self.box_action else None
        if self.box_action:
            self._box_bounds = (np.asarray(act_space.low), np.asarray(act_space.high))
        self._box_tensors: dict[torch.dtype, tuple[torch.Tensor, torch.Tensor]] = {}
        discrete_obs = isinstance(obs_space, (spaces.Discrete, spaces.MultiBinary))
        self.obs_dtype = torch.long if discrete_obs else torch.float32
        self._obs_start = int(obs_space.start) if isinstance(obs_space, spaces.Discrete) else 0

    # -- gym calls ----------------------------------------------------------------------
    def _tensor(self, value, dtype) -> torch.Tensor:
        if (
            type(value) is torch.Tensor
            and value.dtype == dtype
            and (value.is_cpu if self._on_cpu else value.device == self.device)
        ):
            return value  # (a torch env's own tensors: no call into torch on this hot path)
        return torch.as_tensor(value, device=self.device).to(dtype)

    def _obs(self, value) -> torch.Tensor:
        """Observations as the network reads them (see the module docs)."""
        obs = self._tensor(value, self.obs_dtype)
        return obs - self._obs_start if self._obs_start else obs

    def reset(self, seed: int | None = None, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Reset every copy (or those in bool ``mask`` ``[B]``); returns obs ``[B, ...]``."""
        options = None
        if mask is not None:
            options = {"reset_mask": mask if self.batched else mask.cpu().numpy()}
        obs, _ = self.env.reset(seed=seed, options=options)
        return self._obs(obs)

    def step(self, action: torch.Tensor):
        """``action`` ``[B, ...]`` (a network output) -> Gymnasium's five values, as tensors.

        Returns:
            ``(obs, reward, terminated, truncated, info)``: ``[B, ...]`` (float32,
            or int64 for a discrete observation space), float32 ``[B]``, bool
            ``[B]``, bool ``[B]`` and the env's info dict. On a step where any
            copy's episode ended, ``info["final_obs"]`` is a ``[B, ...]`` tensor
            like ``obs`` holding the last observation of each ended episode (the
            other rows equal ``obs``) and ``info["_final_obs"]`` a bool ``[B]``
            tensor saying which rows ended; on other steps neither key is present.
        """
        if self.discrete_action:
            action = action.reshape(self.num_envs)
        elif self.box_action:
            action = action.reshape(self.num_envs, *self.single_action_space.shape)
        if self._action_start is not None:
            action = action + self._action_start
        if not self.batched:
            action = action.cpu().numpy()
            if self.box_action:
                action = self._in_box(action)
        elif self.box_action:
            action = self._in_box_tensor(action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs = self._obs(obs)
        if "_final_obs" in info:
            info = self._final_obs(obs, info)
        return (
            obs,
            self._tensor(reward, torch.float32),
            self._tensor(terminated, torch.bool),
            self._tensor(truncated, torch.bool),
            info,
        )

    def _in_box(self, action: np.ndarray) -> np.ndarray:
        """A numpy env's ``Box`` action ``[B, *shape]``: in the space's dtype (a float one
        rounded for an integer space) and clipped to its bounds; a new array (``action``
        may share the learner's tensor)."""
        if action.dtype != self._box_dtype:
            if np.issubdtype(self._box_dtype, np.integer) and action.dtype.kind == "f":
                action = np.rint(action)
            action = action.astype(self._box_dtype)
        return np.clip(action, *self._box_bounds)

    def _in_box_tensor(self, action: torch.Tensor) -> torch.Tensor:
        """A torch env's ``Box`` action ``[B, *shape]`` clipped to the space's bounds (an
        integer tensor to the integers inside them)."""
        if not action.dtype.is_floating_point:
            low, high = (
                torch.as_tensor(b, dtype=torch.float64, device=action.device)
                for b in self._box_bounds
            )
            return torch.clamp(action.double(), low.ceil(), high.floor()).to(action.dtype)
        bounds = self._box_tensors.get(action.dtype)
        if bounds is None:
            bounds = tuple(
                _inward(torch.as_tensor(b, dtype=torch.float64), action.dtype, side)
                for b, side in zip(self._box_bounds, (1.0, -1.0), strict=True)
            )
            bounds = tuple(b.to(action.device) for b in bounds)
            self._box_tensors[action.dtype] = bounds
        return torch.clamp(action, *bounds)

    def _final_obs(self, obs: torch.Tensor, info: dict) -> dict:
        """``info`` with ``final_obs`` a ``[B, ...]`` tensor and ``_final_obs`` bool ``[B]``."""
        ended = info["_final_obs"]
        if self.batched:  # a torch env: already [B, ...] with obs in the rows that did not end
            final = self._obs(info["final_obs"])
        else:  # a numpy vector env: an object array, None in the rows that did not end
            final = obs.clone()
            rows = np.flatnonzero(ended)
            if rows.size:
                last = np.stack([np.asarray(info["final_obs"][i]) for i in rows])
                final[torch.as_tensor(rows, device=self.device)] = self._obs(last)
        return {**info, "final_obs": final, "_final_obs": self._tensor(ended, torch.bool)}

    def close(self) -> None:
        self.env.close()

    # -- extras used by metrics ---------------------------------------------------------
    @property
    def unwrapped(self):
        return self.env.unwrapped if self.batched else self.env

    def has(self, name: str) -> bool:
        return self.batched and hasattr(self.env, name)

    def render(self, index: int = 0) -> np.ndarray | None:
        if self.batched:
            return self.env.render(index)
        if hasattr(self.env, "envs"):  # SyncVectorEnv: its copies are here
            return self.env.envs[index].render()
        if hasattr(self.env, "call"):  # AsyncVectorEnv: each copy renders in its process
            return self.env.call("render")[index]
        return None

    # -- state for exact resume ---------------------------------------------------------
    def get_state(self) -> dict[str, Any] | None:
        """Everything needed to continue exactly, or ``None`` if this env cannot say.

        For a numpy vector env: each copy's plain attributes (:func:`_plain_state`: its
        position, ``state`` for classic control or ``s`` for toy text, and every other
        number, flag or numeric array), its random generator and its time limit's count.
        """
        if self.batched:
            return self.env.get_state() if hasattr(self.env, "get_state") else None
        if not hasattr(self.env, "envs"):  # (copies in other processes, or no copies at all)
            return None
        copies = []
        for sub in self.env.envs:
            inner = sub.unwrapped
            plain = _plain_state(inner)
            if plain is None:
                return None
            elapsed = _find_attr(sub, "_elapsed_steps")
            copies.append(
                {
                    "attrs": plain,
                    "rng": _plain(inner.np_random.bit_generator.state),
                    "elapsed": -1 if elapsed is None else int(elapsed),
                }
            )
        return {"copies": copies}

    def set_state(self, state: dict[str, Any]) -> None:
        if self.batched:
            self.env.set_state(state)
            return
        self.env.reset()  # arms Gymnasium's wrappers; every copy's state is then overwritten
        for sub, saved in zip(self.env.envs, state["copies"], strict=True):
            inner = sub.unwrapped
            if "attrs" in saved:
                for name, value in saved["attrs"].items():
                    setattr(inner, name, _as_before(value, getattr(inner, name)))
            else:  # (a checkpoint of before the plain attributes: the position only)
                inner.state = saved["state"].numpy().astype(np.asarray(inner.state).dtype)
            inner.np_random.bit_generator.state = saved["rng"]
            if saved["elapsed"] >= 0:
                _set_attr(sub, "_elapsed_steps", saved["elapsed"])
        self.env._autoreset_envs[:] = False


#: where Gymnasium's envs keep their position: classic control, toy text
_POSITIONS = ("state", "s")


def _plain_state(env) -> dict[str, Any] | None:
    """``env``'s attributes that hold a number, a bool or a numeric array, copied (tensors
    for arrays: a checkpoint loads with ``weights_only``); ``None`` when it keeps no
    position under a name of :data:`_POSITIONS` (its state is then unknown here).

    Constants (a grid's size, a threshold) come along and are restored to what they
    were; what changes (the position, a step count, Taxi's ``fickle_step``) is exact.
    """
    if all(getattr(env, name, None) is None for name in _POSITIONS):
        return None
    plain = {}
    for name, value in vars(env).items():
        if isinstance(value, (bool, int, float, np.bool_, np.number)):
            plain[name] = value.item() if isinstance(value, np.generic) else value
        elif isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
            plain[name] = torch.as_tensor(value.copy())
    for name in _POSITIONS:  # (a position held otherwise, e.g. a tuple: as numbers, or none)
        value = getattr(env, name, None)
        if value is not None and name not in plain:
            try:
                plain[name] = torch.as_tensor(np.asarray(value, dtype=np.float64))
            except (TypeError, ValueError):
                return None
    return plain


def _as_before(value, current):
    """A saved plain attribute in the type the env holds it in now (numpy stays numpy, a
    tuple a tuple)."""
    if isinstance(value, torch.Tensor):
        if current is None:
            return value.numpy()
        if isinstance(current, (tuple, list)):
            return type(current)(value.tolist())
        if isinstance(current, torch.Tensor):
            return value.to(current.dtype)
        return value.numpy().astype(np.asarray(current).dtype)
    if isinstance(current, np.generic):
        return type(current)(value)
    return value


def _find_attr(env, name):
    while env is not None:
        if name in vars(env):
            return vars(env)[name]
        env = getattr(env, "env", None)
    return None


def _set_attr(env, name, value) -> None:
    while env is not None:
        if name in vars(env):
            setattr(env, name, value)
            return
        env = getattr(env, "env", None)


def _plain(value):
    """Numpy scalars inside an RNG state dict -> Python ints (safe for weights_only loads)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, np.integer):
        return int(value)
    return value


def _start(space) -> int | torch.Tensor | None:
    """What to add to a learner's action index for ``space``: ``Discrete``'s and
    ``MultiDiscrete``'s ``start`` (``None`` where it is 0 or the space has none)."""
    if isinstance(space, spaces.Discrete):
        return int(space.start) or None
    if isinstance(space, spaces.MultiDiscrete) and np.any(space.start):
        return torch.as_tensor(np.asarray(space.start, dtype=np.int64))
    return None


def check_autoreset(env) -> None:
    """Raise ``ValueError`` unless vector env ``env`` runs with ``AutoresetMode.SAME_STEP``
    (its ``metadata["autoreset_mode"]``; unsaid means ``NEXT_STEP``, as for Gymnasium)."""
    mode = getattr(env, "metadata", {}).get("autoreset_mode", AutoresetMode.NEXT_STEP)
    same = AutoresetMode.SAME_STEP
    if mode in (same, same.value, same.name):  # (the enum, its value "SameStep" or its name)
        return
    raise ValueError(
        f"TorchVectorEnv: the vector env ({type(env).__name__}) runs with autoreset mode "
        f"{mode!r}, but training needs AutoresetMode.SAME_STEP: an ended copy's observation "
        "starts its next episode and info['final_obs'] holds the last one (with NEXT_STEP "
        "the step after an episode's end is a reset whose zero reward a learner would take "
        "for a real transition; with DISABLED nothing restarts the copies). Build it with "
        "gym.make_vec(id, n, vectorization_mode='sync', "
        "vector_kwargs={'autoreset_mode': AutoresetMode.SAME_STEP}), or use "
        "coagents.vector_env.make_vector_env(id, n)"
    )


def takes_tensors(env) -> bool:
    """Whether vector env ``env`` is stepped on torch tensors as they are: it says so with
    ``metadata["torch_tensors"] = True`` (this project's batched rooms); else numpy."""
    return getattr(env, "metadata", {}).get("torch_tensors") is True


def is_torch_env(spec: gym.envs.registration.EnvSpec) -> bool:
    """Whether ``spec`` has one of this project's batched torch implementations."""
    entry = spec.vector_entry_point
    return isinstance(entry, str) and entry.startswith("envs.")


def make_vector_env(
    env_id: str,
    num_envs: int,
    *,
    device: str | torch.device = "cpu",
    max_episode_steps: int | None = None,
    render: bool = False,
    kwargs: dict[str, Any] | None = None,
) -> TorchVectorEnv:
    """``num_envs`` copies of ``env_id`` with same-step autoreset, as a :class:`TorchVectorEnv`.

    Args:
        env_id: a registered Gymnasium id.
        num_envs: copies (trials).
        device: where tensors live (a native torch env also steps there).
        max_episode_steps: truncate episodes at this many steps (``None``: the
            id's own limit, if any).
        render: create the copies with ``render_mode="rgb_array"``.
        kwargs: passed to the environment's constructor.
    """
    spec = check_env_id(env_id)
    device = torch.device(device)
    kwargs = dict(kwargs or {})
    if render:
        kwargs["render_mode"] = "rgb_array"
    if is_torch_env(spec):
        if max_episode_steps is not None:
            kwargs["max_episode_steps"] = max_episode_steps
        env = gym.make_vec(
            env_id,
            num_envs=num_envs,
            vectorization_mode="vector_entry_point",
            device=device,
            autoreset_mode=AutoresetMode.SAME_STEP,
            **kwargs,
        )
    else:
        if max_episode_steps is not None:
            kwargs["max_episode_steps"] = max_episode_steps
        env = gym.make_vec(
            env_id,
            num_envs=num_envs,
            vectorization_mode="sync",
            vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
            **kwargs,
        )
    return TorchVectorEnv(env, device)
