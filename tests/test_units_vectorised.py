"""A population equals its units stepped one by one; B replicas equal B runs.

Every kind of unit is stepped for a few dozen random transitions (random
inputs, rewards, episode ends, TD errors and credit gates) with the same
uniform draws, once as a vectorised population and once as single-unit
modules in a Python loop (or as separate single-replica runs).
"""

from __future__ import annotations

import pytest
import torch

from coagents.hyper import LogUniform, Uniform
from coagents.units import BernoulliActor, GaussianActor, QLambda, SoftmaxActor, TDCritic
from tests.helpers import build_node, load_replica

pytestmark = pytest.mark.usefixtures("both_kernels")  # native and eager paths

B, N, D, STEPS = 3, 5, 4, 40


def q_lambda(n, **kw):
    return QLambda(
        n,
        3,
        alpha=LogUniform(0.01, 0.5),
        lam=Uniform(0, 1),
        epsilon=Uniform(0, 0.5),
        temperature=Uniform(0.5, 2),
        init_std=0.3,
        **kw,
    )


KINDS = {
    "qlambda-watkins-egreedy": lambda n: q_lambda(n),
    "qlambda-watkins-softmax": lambda n: q_lambda(n, exploration="softmax"),
    "qlambda-sarsa-replacing": lambda n: q_lambda(n, algorithm="sarsa", traces="replacing"),
    "qlambda-normalized": lambda n: q_lambda(n, normalize_step=True),
    "bernoulli": lambda n: BernoulliActor(
        n, alpha=LogUniform(0.01, 0.5), lam=Uniform(0, 1), init_std=0.5
    ),
    "bernoulli-state-independent": lambda n: BernoulliActor(
        n, alpha=LogUniform(0.01, 0.5), lam=Uniform(0, 1), state_independent=True, init_std=0.5
    ),
    "gaussian": lambda n: GaussianActor(
        n,
        alpha=LogUniform(0.01, 0.5),
        alpha_sigma=LogUniform(0.01, 0.1),
        lam=Uniform(0, 1),
        sigma=Uniform(0.2, 2.0),
        low=-1.5,
        high=1.0,
        init_std=0.5,
    ),
    "gaussian-raw-score-fixed-sigma": lambda n: GaussianActor(
        n, alpha=0.01, lam=0.5, sigma=Uniform(0.5, 1), learn_sigma=False, scale_mean_score=False
    ),
    "softmax": lambda n: SoftmaxActor(
        n,
        3,
        alpha=LogUniform(0.01, 0.5),
        lam=Uniform(0, 1),
        temperature=Uniform(0.5, 2),
        init_std=0.5,
    ),
}


def unit_slices(pop, i):
    """(name, population slice, single-unit full tensor) pairs of per-unit state."""
    if isinstance(pop, QLambda):
        A = pop.n_actions
        cols = slice(i * A, (i + 1) * A)
        return {
            "weight": pop.weight[:, :, cols],
            "trace": pop.trace[:, :, cols],
            "alpha": pop.alpha[:, i : i + 1],
            "gamma": pop.gamma[:, i : i + 1],
            "lam": pop.lam[:, i : i + 1],
            "epsilon" if pop.exploration == "epsilon_greedy" else "temperature": getattr(
                pop, "epsilon" if pop.exploration == "epsilon_greedy" else "temperature"
            )[:, i : i + 1],
        }
    out = {
        "weight": pop.weight[:, i : i + 1],
        "trace": pop.trace[:, i : i + 1],
        "alpha": pop.alpha[:, i : i + 1],
        "gamma": pop.gamma[:, i : i + 1],
        "lam": pop.lam[:, i : i + 1],
    }
    if isinstance(pop, SoftmaxActor):
        out["temperature"] = pop.temperature[:, i : i + 1]
    if isinstance(pop, GaussianActor):
        for name in ("alpha_sigma", "sigma0", "log_sigma", "trace_sigma"):
            out[name] = getattr(pop, name)[:, i : i + 1]
    return out


def random_transitions(seed, noise_shape, in_features=D):
    g = torch.Generator().manual_seed(seed)
    for _ in range(STEPS):
        yield dict(
            x=torch.rand(B, in_features, generator=g) * 2 - 1,
            noise=torch.rand(noise_shape, generator=g),
            reward=torch.randn(B, generator=g),
            done=torch.rand(B, generator=g) < 0.15,
            td_error=torch.randn(B, generator=g),
            active=torch.rand(B, N, generator=g) < 0.7,
            mask=torch.rand(B, generator=g) < 0.9,
        )


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_population_equals_loop_of_single_units(kind):
    pop = build_node(KINDS[kind](N), D, batch_size=B, seed=1)
    singles = [build_node(KINDS[kind](1), D, batch_size=B, seed=2) for _ in range(N)]
    for i, single in enumerate(singles):
        for name, value in unit_slices(pop, i).items():
            getattr(single, name).copy_(value)
    for step in random_transitions(3, pop.noise_shape()):
        out = pop.act(step["x"], noise=step["noise"])
        for i, single in enumerate(singles):
            single_out = single.act(step["x"], noise=step["noise"][:, i : i + 1])
            if out.dtype == torch.long:
                assert torch.equal(out[:, i : i + 1], single_out), f"unit {i} acted differently"
            else:  # real actions: up to the rounding of the (batched) dot products
                torch.testing.assert_close(out[:, i : i + 1], single_out, atol=1e-6, rtol=1e-6)
        kwargs = dict(td_error=step["td_error"], mask=step["mask"])
        pop_delta = pop.learn(step["reward"], step["done"], active=step["active"], **kwargs)
        for i, single in enumerate(singles):
            delta = single.learn(
                step["reward"], step["done"], active=step["active"][:, i : i + 1], **kwargs
            )
            if pop_delta is not None:
                torch.testing.assert_close(pop_delta[:, i : i + 1], delta, atol=1e-6, rtol=0)
    for i, single in enumerate(singles):
        for name, value in unit_slices(pop, i).items():
            torch.testing.assert_close(
                value, getattr(single, name), atol=1e-6, rtol=1e-6, msg=f"unit {i}: {name} differs"
            )


def critic():
    return TDCritic(alpha=LogUniform(0.01, 0.3), lam=Uniform(0, 1), init_std=0.3)


@pytest.mark.parametrize("kind", sorted(KINDS) + ["critic"])
def test_batched_replicas_equal_separate_runs(kind):
    make = critic if kind == "critic" else (lambda: KINDS[kind](N))
    batched = build_node(make(), D, batch_size=B, seed=4)
    runs = [build_node(make(), D, batch_size=1, seed=5) for _ in range(B)]
    for b, run in enumerate(runs):
        load_replica(run, batched, b)
    noise_shape = batched.noise_shape() or (B, 1)
    for step in random_transitions(6, noise_shape):
        out = batched.act(step["x"], noise=step["noise"] if batched.stochastic else None)
        deltas = batched.learn(
            step["reward"],
            step["done"],
            td_error=step["td_error"],
            active=step["active"] if kind != "critic" else None,
            mask=step["mask"],
        )
        for b, run in enumerate(runs):
            sl = slice(b, b + 1)
            run_out = run.act(step["x"][sl], noise=step["noise"][sl] if run.stochastic else None)
            torch.testing.assert_close(out[sl], run_out, atol=1e-6, rtol=0)
            delta = run.learn(
                step["reward"][sl],
                step["done"][sl],
                td_error=step["td_error"][sl],
                active=step["active"][sl] if kind != "critic" else None,
                mask=step["mask"][sl],
            )
            if deltas is not None:
                torch.testing.assert_close(deltas[sl], delta, atol=1e-6, rtol=0)
    for b, run in enumerate(runs):
        for key, value in run.state_dict().items():
            torch.testing.assert_close(
                batched.state_dict()[key][b : b + 1],
                value,
                atol=1e-6,
                rtol=1e-6,
                msg=f"replica {b}: {key}",
            )
