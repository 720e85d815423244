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
float tensor.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

import envs  # noqa: F401  (registers the LIDAR rooms)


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
        self.env = env
        self.device = device
        self._on_cpu = torch.device(device).type == "cpu"  # (is_cpu: cheaper than a device)
        self.num_envs = env.num_envs
        self.single_observation_space = env.single_observation_space
        self.single_action_space = env.single_action_space
        self.batched = not isinstance(env, gym.vector.SyncVectorEnv)
        self.discrete_action = isinstance(self.single_action_space, spaces.Discrete)
        self.box_action = isinstance(self.single_action_space, spaces.Box)

    # -- gym calls ----------------------------------------------------------------------
    def _tensor(self, value, dtype) -> torch.Tensor:
        if (
            type(value) is torch.Tensor
            and value.dtype == dtype
            and (value.is_cpu if self._on_cpu else value.device == self.device)
        ):
            return value  # (a torch env's own tensors: no call into torch on this hot path)
        return torch.as_tensor(value, device=self.device).to(dtype)

    def reset(self, seed: int | None = None, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Reset every copy (or those in bool ``mask`` ``[B]``); returns obs ``[B, ...]``."""
        options = None
        if mask is not None:
            options = {"reset_mask": mask if self.batched else mask.cpu().numpy()}
        obs, _ = self.env.reset(seed=seed, options=options)
        return self._tensor(obs, torch.float32)

    def step(self, action: torch.Tensor):
        """``action`` ``[B, ...]`` (a network output) -> Gymnasium's five values, as tensors.

        Returns:
            ``(obs, reward, terminated, truncated, info)``: float32 ``[B, ...]``,
            float32 ``[B]``, bool ``[B]``, bool ``[B]`` and the env's info
            dict. On a step where any copy's episode ended, ``info["final_obs"]``
            is a float32 ``[B, ...]`` tensor holding the last observation of
            each ended episode (the other rows equal ``obs``) and
            ``info["_final_obs"]`` a bool ``[B]`` tensor saying which rows ended;
            on other steps neither key is present.
        """
        if self.discrete_action:
            action = action.reshape(self.num_envs)
        elif self.box_action:
            action = action.reshape(self.num_envs, *self.single_action_space.shape)
        if self.batched:  # a torch env: its tensors as they are
            obs, reward, terminated, truncated, info = self.env.step(action)
            obs, reward = self._tensor(obs, torch.float32), self._tensor(reward, torch.float32)
            terminated = self._tensor(terminated, torch.bool)
            truncated = self._tensor(truncated, torch.bool)
            if "_final_obs" in info:
                info = self._final_obs(obs, info)
            return obs, reward, terminated, truncated, info
        if not self.batched:
            action = action.cpu().numpy()
        obs, reward, terminated, truncated, info = self.env.step(action)
        obs = self._tensor(obs, torch.float32)
        if "_final_obs" in info:
            info = self._final_obs(obs, info)
        return (
            obs,
            self._tensor(reward, torch.float32),
            self._tensor(terminated, torch.bool),
            self._tensor(truncated, torch.bool),
            info,
        )

    def _final_obs(self, obs: torch.Tensor, info: dict) -> dict:
        """``info`` with ``final_obs`` a ``[B, ...]`` tensor and ``_final_obs`` bool ``[B]``."""
        ended = info["_final_obs"]
        if self.batched:  # a torch env: already [B, ...] with obs in the rows that did not end
            final = self._tensor(info["final_obs"], torch.float32)
        else:  # SyncVectorEnv: an object array, None in the rows that did not end
            final = obs.clone()
            rows = np.flatnonzero(ended)
            if rows.size:
                last = np.stack([np.asarray(info["final_obs"][i]) for i in rows])
                final[torch.as_tensor(rows, device=self.device)] = self._tensor(last, torch.float32)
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
        return self.env.envs[index].render()

    # -- state for exact resume ---------------------------------------------------------
    def get_state(self) -> dict[str, Any] | None:
        """Everything needed to continue exactly, or ``None`` if this env cannot say."""
        if self.batched:
            return self.env.get_state() if hasattr(self.env, "get_state") else None
        copies = []
        for sub in self.env.envs:
            inner = sub.unwrapped
            if not hasattr(inner, "state") or inner.state is None:
                return None
            elapsed = _find_attr(sub, "_elapsed_steps")
            copies.append(
                {
                    "state": torch.as_tensor(np.asarray(inner.state, dtype=np.float64)),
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
            inner.state = saved["state"].numpy().astype(np.asarray(inner.state).dtype)
            inner.np_random.bit_generator.state = saved["rng"]
            if saved["elapsed"] >= 0:
                _set_attr(sub, "_elapsed_steps", saved["elapsed"])
        self.env._autoreset_envs[:] = False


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
