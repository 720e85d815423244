"""The node interface shared by every vertex of a coagent network.

A node is configured first (hyperparameters only, e.g. from a Hydra config)
and *built* later by the network, which knows what feeds it: the shapes of
its inputs, the number of replicas (trials) ``B`` run side by side, the device
and a CPU generator for the build-time draws (initial weights, per-unit
hyperparameters). Building allocates every tensor, so the same config can be
reused for any batch size.

At run time every node follows the learner protocol of
:mod:`coagents.learner`:

``act(*inputs)``
    compute the output for the current inputs (sampling, for stochastic
    nodes) and cache what the local learning rule will need;
``act_final(*inputs)``
    on a step where some replica's episode was *truncated* (a time limit, not
    a terminal state), the output at the final inputs of the ended episode,
    computed with the current parameters before ``act`` reads the next
    episode's first inputs; it caches only what the next ``learn`` needs to
    bootstrap from the final state (a TD learner's value there) and leaves
    every other cache alone;
``learn(reward, terminated, truncated, ...)``
    update from the transition that ended with the latest ``act`` (the
    cached previous and current inputs and outputs): Algorithm 1's
    ``theta <- Xi(s, u, a, r, s', u', a', theta)``; no bootstrap where
    ``terminated``, a bootstrap from the final state where ``truncated``;
    traces cleared after either;
``reset(mask)``
    clear episodic state (eligibility traces) of the replicas in ``mask``.

Greedy mode (``node.eval()`` / ``node.train(False)``): ``act`` returns the
most likely output (argmax for Q units, the likelier value for actors, the
mean for Gaussian actors), draws no noise and changes no state, so training
continues exactly where it stopped after ``train()``; ``learn`` raises.
``node(inputs)`` is ``node.act(inputs)``.

Nothing here uses autograd: outputs are sampled values that cross node
boundaries detached, and every update is an explicit in-place rule under
``torch.no_grad()``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from coagents.noise import UniformNoise


@dataclass(frozen=True)
class OutputSpec:
    """What a node emits per replica.

    Attributes:
        shape: the output's shape without the batch dimension, e.g. ``(1000,)``
            for 1000 binary features or ``(10, 50)`` for ten motor primitives
            of 50 actuators.
        n_actions: for discrete outputs, how many values each entry takes
            (entries are ``torch.long`` in ``[0, n_actions)``); ``None`` for
            real-valued outputs (``float``).
        low, high: known bounds of real-valued outputs (``None`` if unknown);
            bases use them to scale their inputs to ``[0, 1]``.
    """

    shape: tuple[int, ...]
    n_actions: int | None = None
    low: torch.Tensor | None = None
    high: torch.Tensor | None = None

    @property
    def numel(self) -> int:
        n = 1
        for d in self.shape:
            n *= d
        return n

    @property
    def features(self) -> int:
        """The length of the output once flattened into a feature vector."""
        return self.numel

    def describe(self) -> str:
        kind = "real" if self.n_actions is None else f"discrete({self.n_actions})"
        return f"{kind} {tuple(self.shape)}"


@dataclass(frozen=True)
class BuildContext:
    """What the network hands a node when it builds it."""

    batch_size: int
    device: torch.device
    dtype: torch.dtype
    generator: torch.Generator  # CPU generator for build-time draws
    name: str  # the node's name in the network, for error messages
    noise: UniformNoise | None = None  # run-time draws (nested networks share them)


class Node(nn.Module):
    """Base class of all network nodes (units, structural nodes, networks).

    Subclasses set the class attributes below and implement :meth:`build`
    and :meth:`act`; learning nodes implement :meth:`learn` and :meth:`reset`.
    """

    #: has a local learning rule (``learn`` updates parameters)
    learns: bool = False
    #: its learning rule needs a TD error broadcast by a critic
    needs_td_error: bool = False
    #: computes a TD error in ``learn`` and returns it for broadcasting
    is_critic: bool = False
    #: samples its output (``act`` draws random numbers)
    stochastic: bool = False

    def __init__(self) -> None:
        super().__init__()
        self.output: OutputSpec | None = None
        self.batch_size: int | None = None
        self.node_name: str = type(self).__name__

    # -- construction -----------------------------------------------------------------
    def build(self, inputs: list[OutputSpec], ctx: BuildContext) -> OutputSpec:
        """Allocate tensors for ``ctx.batch_size`` replicas fed by ``inputs``.

        Returns the node's :class:`OutputSpec`. Raises ``ValueError`` naming
        ``ctx.name`` when the inputs do not fit.
        """
        raise NotImplementedError

    def _begin_build(self, ctx: BuildContext) -> None:
        if self.output is not None:
            raise RuntimeError(
                f"node '{ctx.name}' ({type(self).__name__}) is already built; "
                "create a new module for each network"
            )
        self.batch_size = ctx.batch_size
        self.node_name = ctx.name

    @property
    def built(self) -> bool:
        return self.output is not None

    # -- run time ---------------------------------------------------------------------
    def noise_shape(self) -> tuple[int, ...] | None:
        """Shape of the uniform draws ``act`` consumes (``None``: deterministic)."""
        return None

    def act(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, *inputs: torch.Tensor, **kwargs) -> torch.Tensor:
        """``node(inputs)`` is :meth:`act` (a node has no other forward computation)."""
        return self.act(*inputs, **kwargs)

    def act_final(self, *inputs: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """The output at the final inputs of a truncated episode (see the module docs).

        Must not change the caches :meth:`act` keeps. Nodes whose ``act`` keeps
        no state can set ``act_final = act`` in their class; the default raises,
        so that a stateful node never silently corrupts its caches.
        """
        raise NotImplementedError(
            f"node '{self.node_name}' ({type(self).__name__}) has no act_final, so the network "
            "cannot bootstrap from the final observation of a truncated episode; implement "
            "act_final (the output at the final inputs, leaving act's caches alone), or set "
            "act_final = act in the class if act keeps no state"
        )

    def learn(
        self,
        reward: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor | None = None,
        *,
        td_error: torch.Tensor | None = None,
        active: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
    ) -> torch.Tensor | None:
        """Local update from the last transition.

        Args:
            reward: ``[B]`` float, the reward of the transition.
            terminated: ``[B]`` bool, the transition reached a terminal state:
                no bootstrapping, and traces are cleared after the update.
            truncated: ``[B]`` bool, the episode was cut (time limit): TD
                learners bootstrap from the values :meth:`act_final` cached,
                then clear traces; ``None`` means no replica was truncated
                (networks pass ``None`` on such steps). A replica with both
                flags counts as terminated.
            td_error: ``[B]`` float, the broadcast TD error (for nodes with
                ``needs_td_error``).
            active: bool, broadcastable to ``[B, *output.shape]``: which units'
                outputs were used downstream at the previous step (credit
                gating by a multiplexer); ``None`` means all.
            mask: ``[B]`` bool, replicas that learn (``None``: all). Frozen
                replicas (finished trials) keep their parameters.

        Returns:
            the TD error(s) the node computed (``[B]`` for a critic, ``[B, n]``
            for a population of Q-learners), or ``None``.
        """
        return None

    def _check_training(self) -> None:
        """``learn`` in greedy mode is a mistake: say so."""
        if not self.training:
            raise RuntimeError(
                f"node '{self.node_name}' ({type(self).__name__}) is in greedy (eval) mode, "
                "where it does not learn; call train() before learn()"
            )

    def reset(self, mask: torch.Tensor) -> None:
        """Clear episodic state (traces) of the replicas where ``mask`` ([B] bool) is set."""

    def extra_repr(self) -> str:
        return f"output={self.output.describe()}" if self.output is not None else "unbuilt"
