"""The command ``python -m coagents.comdp``: tabular APCA(k) against the exact optimum.

On a random finite MDP whose agent sees only the coagent's code ``u`` (so the
coagent's mapping ``f: S -> U`` is the agent's whole view of the state), it runs
Algorithm 1 with a tabular agent and coagent for each ``k``, evaluates the
learned greedy pair exactly, and prints it next to the best deterministic pair
(brute force, checked against the CoMDP route of Theorem 2), the optimum of the
base MDP (an upper bound) and the uniformly random policy.
``--example`` prints the three-state walk-through of ``docs/comdp.md`` instead.
"""

from __future__ import annotations

import argparse
import statistics
import time

from coagents.comdp.evaluation import policy_iteration
from coagents.comdp.example import print_example
from coagents.comdp.finite_mdp import random_mdp
from coagents.comdp.search import best_deterministic_pair, best_pair_via_comdp, uniform_return
from coagents.comdp.tabular import RULES
from coagents.comdp.training import AGENT_VIEWS, run_apca

DEFAULT_K = ("0", "1", "10", "100", "inf")


def parse_k(text: str, steps: int) -> int:
    """``"inf"`` -> ``steps + 1`` (no switch happens within the run); otherwise an int >= 0."""
    if text.lower() in ("inf", "infinity", "∞"):
        return steps + 1
    k = int(text)
    if k < 0:
        raise argparse.ArgumentTypeError(f"k must be >= 0 or 'inf', got {text}")
    return k


def _int_at_least(minimum: int):
    def parse(text: str) -> int:
        value = int(text)
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text}")
        return value

    parse.__name__ = f"integer >= {minimum}"  # argparse names the type in its message
    return parse


POSITIVE, NON_NEGATIVE = _int_at_least(1), _int_at_least(0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m coagents.comdp",
        description="Tabular APCA(k) on a random finite MDP, compared with the exact optimum "
        "over deterministic (agent, coagent) pairs. The agent sees only the coagent's code u.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--example", action="store_true", help="print the 3-state walk-through and exit")
    g = p.add_argument_group("base MDP (coagents.comdp.random_mdp)")
    g.add_argument("--states", type=POSITIVE, default=10, help="S, including terminal states")
    g.add_argument("--actions", type=POSITIVE, default=4, help="A")
    g.add_argument("--codes", type=POSITIVE, default=2, help="U, the coagent's output set size")
    g.add_argument("--branching", type=POSITIVE, default=3, help="successors per (s, a)")
    g.add_argument("--terminal", type=NON_NEGATIVE, default=1, help="number of terminal states")
    g.add_argument("--gamma", type=float, default=0.9)
    g.add_argument(
        "--reward-values",
        type=NON_NEGATIVE,
        default=0,
        help="if > 0, sampled rewards from a distribution over this many values",
    )
    g.add_argument("--mdp-seed", type=int, default=0)
    g = p.add_argument_group("learning (Algorithm 1 with tabular learners)")
    g.add_argument(
        "--k",
        nargs="+",
        default=list(DEFAULT_K),
        help="APCA block lengths; 'inf' means k = steps + 1",
    )
    g.add_argument("--steps", type=NON_NEGATIVE, default=200_000, help="steps of M per run")
    g.add_argument(
        "--runs", type=POSITIVE, default=5, help="learning runs per k (seeds seed..seed+runs-1)"
    )
    g.add_argument("--seed", type=int, default=0, help="first learning seed")
    g.add_argument("--rule", choices=RULES, default="q-learning")
    g.add_argument("--alpha", type=float, default=0.03)
    g.add_argument("--epsilon", type=float, default=0.1)
    g.add_argument(
        "--agent-view",
        choices=AGENT_VIEWS,
        default="u",
        help="what the agent observes: u only, or (s, u)",
    )
    g.add_argument("--max-episode-steps", type=POSITIVE, default=1000)
    g.add_argument(
        "--margin", type=float, default=0.2, help="count runs whose J is within this of the best"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.example:
        print_example()
        return 0
    start = time.perf_counter()
    try:  # bad --states/--terminal/--branching/--gamma: a usage error, not a traceback
        mdp = random_mdp(
            args.states,
            args.actions,
            gamma=args.gamma,
            branching=args.branching,
            n_terminal=args.terminal,
            n_reward_values=args.reward_values,
            seed=args.mdp_seed,
        )
    except ValueError as err:
        build_parser().error(str(err))
    U = args.codes
    j_star = float(policy_iteration(mdp)[0] @ mdp.d0)
    print(
        f"Base MDP: random_mdp(S={args.states}, A={args.actions}, branching={args.branching}, "
        f"n_terminal={args.terminal}, gamma={args.gamma}, seed={args.mdp_seed}); U={U}; "
        f"agent sees {'only u' if args.agent_view == 'u' else '(s, u)'}"
    )
    print("Reference returns J (exact):")

    def reference(label: str, value: float, note: str = "") -> None:
        print(f"  {label:<56} {value:9.4f}{note}")

    if args.agent_view == "u":
        best = best_deterministic_pair(mdp, U)
        via = best_pair_via_comdp(mdp, U)
        n_pairs = args.actions**U * U ** (args.states - args.terminal)
        reference(
            f"best deterministic (phi, f), brute force ({n_pairs} pairs)",
            best.J,
            f"   phi={best.phi.tolist()}, f={best.f.tolist()}",
        )
        reference("same, via policy iteration on each phi's CoMDP", via.J)
        target = best.J
    else:
        print("  (the agent sees (s, u): the best pair is the optimum of M)")
        target = j_star
    reference("optimum of M over all policies (upper bound)", j_star)
    reference("uniformly random policy", uniform_return(mdp))

    ks = [(text, parse_k(text, args.steps)) for text in args.k]
    print(
        f"\nAPCA(k): tabular {args.rule} agent and coagent, {args.steps} steps, "
        f"alpha={args.alpha}, epsilon={args.epsilon}, {args.runs} runs "
        f"(seeds {args.seed}..{args.seed + args.runs - 1});\n"
        f"J of the learned greedy pair, evaluated exactly; "
        f"'at best': within 1e-6 of {target:.4f}; 'near': within {args.margin:g}"
    )
    print(
        f"  {'k':>11} {'mean J':>9} {'min J':>9} {'max J':>9} {'at best':>8} {'near':>8} "
        f"{'coagent updates':>16}"
    )
    for text, k in ks:
        results = [
            run_apca(
                mdp,
                n_codes=U,
                k=k,
                steps=args.steps,
                seed=args.seed + r,
                agent_view=args.agent_view,
                alpha=args.alpha,
                epsilon=args.epsilon,
                rule=args.rule,
                max_episode_steps=args.max_episode_steps,
            )
            for r in range(args.runs)
        ]
        js = [res.J for res in results]
        hits = sum(abs(j - target) < 1e-6 for j in js)
        near = sum(j >= target - args.margin for j in js)
        label = f"inf({k})" if text.lower() in ("inf", "infinity", "∞") else str(k)
        print(
            f"  {label:>11} {statistics.fmean(js):9.4f} {min(js):9.4f} {max(js):9.4f} "
            f"{hits:>4}/{args.runs:<3} {near:>4}/{args.runs:<3} {results[0].coagent_updates:>16}"
        )
    print(f"({time.perf_counter() - start:.1f} s)")
    return 0
