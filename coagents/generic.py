"""A coagent network for any environment with a ``Box``, ``Discrete`` or ``MultiBinary``
observation space.

:class:`GenericNetwork` is a recipe: it holds the hyperparameters and builds a
:class:`~coagents.network.CoagentNetwork` once it sees the spaces
(:meth:`GenericNetwork.setup`, which the trainer calls), so one config serves
CartPole, Acrobot, the LIDAR room, FrozenLake and any other task of these spaces::

    obs -> basis (Fourier, inputs scaled by their bounds; for a Discrete or
              MultiBinary observation, its one-hot code: a table of states)
        -> features: Q(lambda) coagents learning binary features of the basis
        -> state = [basis, features]
        -> agent, over the state:
           Discrete(n) actions: a Q(lambda) agent picks the action;
           MultiBinary(m) actions: a Q(lambda) agent picks one of
           ``n_primitives`` motor primitives (state-independent Bernoulli
           actor-critic coagents on a TD(lambda) critic over the state), as in
           the paper's network;
           Box actions: a Gaussian actor (one unit per action dimension, a
           mean linear in the state, a learned standard deviation, actions
           clipped to the space's bounds) on a TD(lambda) critic over the state.

The feature coagents learn from their own rewards-and-TD rule (Q(lambda) on
the network's reward, as the paper's feature coagents do) whatever the
action space, so the continuous network is the discrete one with its last
layer swapped: one recipe, the same APCA groups (``[[agent], [features]]``).
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces

from coagents.network import CoagentNetwork, Wire
from coagents.nodes import BasisNode, Concat, Multiplexer, OneHot
from coagents.spaces import FLATTEN_HINT
from coagents.units import BernoulliActor, GaussianActor, QLambda, TDCritic

#: the Gaussian actor's settings unless ``actor`` says otherwise (those of
#: conf/network/generic.yaml; see there for how they were chosen)
ACTOR_DEFAULTS = dict(
    alpha=0.003, alpha_sigma=0.001, gamma=0.99, lam=0.9, normalize_step=True, sigma="auto"
)


class GenericNetwork:
    """Hyperparameters of the generic network; :meth:`setup` builds it.

    Args:
        basis: ``"fourier"``, ``"polynomial"`` or ``"identity"``.
        order: basis order.
        coupled: coupled Fourier basis (``(order+1)^d`` terms) instead of the
            uncoupled one (``d order + 1`` terms); ``"auto"``: coupled when it
            has at most ``max_coupled_terms`` terms.
        obs_low, obs_high: bounds for scaling the observations (default: the
            observation space's, which must then be finite).
        n_features: feature coagents (0: none, the agent reads the basis only).
        features: keyword arguments of the features' :class:`QLambda`.
        agent: keyword arguments of the agent's :class:`QLambda`.
        n_primitives: motor primitives for ``MultiBinary`` action spaces.
        primitives, critic: keyword arguments of the primitives'
            :class:`BernoulliActor` and of the :class:`TDCritic` (of the
            primitives, or of the Gaussian actor).
        actor: keyword arguments of the :class:`GaussianActor` for ``Box``
            action spaces. ``sigma``, ``sigma_min`` and ``sigma_max`` may be
            ``auto`` (the default): a quarter, a fortieth and a half of the
            action range (of ``[-2, 2]`` if unbounded), so that exploration
            starts wide, never collapses, and never mostly hits the bounds.
            ``low`` and ``high`` default to the space's bounds; given (a number
            or one per entry), they replace them, and the ``auto`` sigmas follow
            them (bounds wider than the space's are warned about at setup: the
            env gets actions clipped to the space's; :mod:`coagents.spaces`).
        apca: as for :class:`CoagentNetwork` (groups may name ``agent``,
            ``features``, ``primitives``; names of nodes that these spaces do
            not give the network are left out).
    """

    def __init__(
        self,
        basis: str = "fourier",
        order: int = 3,
        coupled: bool | str = "auto",
        obs_low=None,
        obs_high=None,
        n_features: int = 32,
        features: dict | None = None,
        agent: dict | None = None,
        n_primitives: int = 10,
        primitives: dict | None = None,
        critic: dict | None = None,
        actor: dict | None = None,
        apca: dict | None = None,
        max_coupled_terms: int = 1024,
    ) -> None:
        if coupled not in (True, False, "auto"):
            raise ValueError(
                f"GenericNetwork: coupled must be true, false or 'auto', got {coupled!r}"
            )
        self.coupled, self.max_coupled_terms = coupled, int(max_coupled_terms)
        self.basis = dict(kind=basis, order=order, low=obs_low, high=obs_high)
        self.n_features = int(n_features)
        self.features = dict(features or {})
        self.agent = dict(agent or {})
        self.n_primitives = int(n_primitives)
        self.primitives = dict(primitives or {})
        self.critic = dict(critic or {})
        # TDCritic has no initial value of its own: set here through its bias weight
        self.critic_init_value = float(self.critic.pop("init_value", 0.0))
        self.actor = {**ACTOR_DEFAULTS, **dict(actor or {})}
        self.apca = apca

    def nodes(
        self, observation_space: spaces.Space, action_space: spaces.Space
    ) -> tuple[dict[str, Wire], str]:
        """The node spec and output name for these spaces."""
        coupled = self.coupled
        if coupled == "auto" and isinstance(observation_space, spaces.Box):
            d = int(np.prod(observation_space.shape))
            coupled = (self.basis["order"] + 1) ** d <= self.max_coupled_terms
        if isinstance(observation_space, (spaces.Discrete, spaces.MultiBinary)):
            nodes = {"basis": Wire(OneHot(), ["obs"])}  # (a table of states: no order, no bounds)
        else:
            nodes = {"basis": Wire(BasisNode(coupled=coupled, **self.basis), ["obs"])}
        state = "basis"
        if self.n_features > 0:
            nodes["features"] = Wire(QLambda(self.n_features, 2, **self.features), ["basis"])
            nodes["state"] = Wire(Concat(), ["basis", "features"])
            state = "state"
        if isinstance(action_space, spaces.Discrete):
            nodes["agent"] = Wire(QLambda(1, int(action_space.n), **self.agent), [state])
            return nodes, "agent"
        if isinstance(action_space, spaces.MultiBinary):
            shape = (self.n_primitives, *(int(d) for d in np.atleast_1d(action_space.n)))
            nodes["agent"] = Wire(QLambda(1, self.n_primitives, **self.agent), [state])
            nodes["critic"] = Wire(TDCritic(**self.critic), [state])
            nodes["primitives"] = Wire(
                BernoulliActor(shape, state_independent=True, **self.primitives),
                [state],
                critic="critic",
            )
            nodes["action"] = Wire(Multiplexer(), ["agent", "primitives"])
            return nodes, "action"
        if isinstance(action_space, spaces.Box):
            nodes["critic"] = Wire(TDCritic(**self.critic), [state])
            nodes["agent"] = Wire(self._gaussian(action_space), [state], critic="critic")
            return nodes, "agent"
        raise TypeError(
            "GenericNetwork supports Discrete, MultiBinary and Box action spaces, "
            f"got {action_space}"
        )

    def _apca(self, nodes: dict[str, Wire]):
        """``apca`` with its groups cut to the nodes built for these spaces.

        One config serves every action space (and ``n_features: 0``), so a
        group may name a node this network does not have; such names are
        dropped (and groups left empty). If fewer than two groups remain for
        ``k > 0``, the network says so (nothing would alternate).
        """
        apca = self.apca
        if apca is None or not hasattr(apca, "get") or not apca.get("groups"):
            return apca
        groups = [[n for n in group if n in nodes] for group in apca["groups"]]
        return {**apca, "groups": [g for g in groups if g]}

    def _gaussian(self, space: spaces.Box) -> GaussianActor:
        """The Gaussian actor for ``space`` (one unit per entry; one for a scalar ``Box``):
        clipped to its bounds, each side of each entry where finite (``actor.low`` /
        ``actor.high``, where given, in their place: a number or one per entry); the
        ``auto`` sigmas from the mean range of the entries bounded on both sides (4, as
        for ``[-2, 2]``, where none is)."""
        kwargs = dict(self.actor)
        low = _actor_bound(kwargs.pop("low", None), space, "low")
        high = _actor_bound(kwargs.pop("high", None), space, "high")
        both = np.isfinite(low) & np.isfinite(high)
        width = float(np.mean((high - low)[both])) if both.any() else 4.0
        for key, fraction in (("sigma", 1 / 4), ("sigma_min", 1 / 40), ("sigma_max", 1 / 2)):
            if kwargs.get(key, "auto") == "auto":
                kwargs[key] = width * fraction
        bounded = np.isfinite(low).any() or np.isfinite(high).any()
        bounds = dict(low=low.tolist(), high=high.tolist()) if bounded else {}
        shape = tuple(int(d) for d in space.shape) or 1  # (a scalar Box: one unit)
        return GaussianActor(shape, **bounds, **kwargs)

    def setup(self, observation_space: spaces.Space, action_space: spaces.Space, **kwargs):
        """Build the network for these spaces; ``kwargs`` as for :meth:`CoagentNetwork.setup`."""
        if not isinstance(observation_space, (spaces.Box, spaces.Discrete, spaces.MultiBinary)):
            raise TypeError(
                "GenericNetwork needs a Box, Discrete or MultiBinary observation space, got "
                f"{observation_space}" + FLATTEN_HINT
            )
        if not isinstance(observation_space, spaces.Box) and (
            self.basis["low"] is not None or self.basis["high"] is not None
        ):
            raise ValueError(
                "GenericNetwork: obs_low/obs_high scale Box observations; the observation "
                f"space {observation_space} is discrete (one-hot coded)"
            )
        nodes, output = self.nodes(observation_space, action_space)
        network = CoagentNetwork(nodes, output=output, apca=self._apca(nodes))
        network = network.setup(observation_space, action_space, **kwargs)
        if self.critic_init_value and "critic" in network.nodes:
            with torch.no_grad():  # v(s) starts at init_value (optimism, like QLambda's)
                network.nodes["critic"].weight[:, -1] += self.critic_init_value
        return network


def _actor_bound(value, space: spaces.Box, side: str) -> np.ndarray:
    """The actor's ``side`` bound ``[numel]`` (float64): ``value`` (``actor.low`` or
    ``actor.high``: a number or one per entry of ``space``) or, if ``None``, the
    space's. Bounds wider than the space's are the user's to choose: the network
    warns, and the env gets actions clipped to the space's (:mod:`coagents.spaces`)."""
    n = int(np.prod(space.shape))
    if value is None:
        return np.asarray(getattr(space, side), dtype=np.float64).reshape(n)
    try:
        given = np.asarray(value, dtype=np.float64).flatten()
    except (TypeError, ValueError):
        given = None
    if given is None or given.size not in (1, n):
        raise ValueError(
            f"GenericNetwork: actor.{side} must be a number or a list of {n} (one per entry "
            f"of the action space {space}), got {value!r}"
        )
    return np.broadcast_to(given, (n,)).copy()
