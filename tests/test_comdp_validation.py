"""Every public function of coagents.comdp validates its policies and MDP the same way.

One shared checker (``coagents.comdp.validation.as_distributions``) for every table of
probabilities; one for MDPs (``check_mdp``); one for discounts (``check_gamma``). The
tests run each kind of bad input through every function that takes that argument,
and check that the list of functions is complete (a new public function taking
``mdp``, ``pi``, ``f``, ``policy`` or ``phi`` fails here until it is added).
"""

import dataclasses
import inspect
import re
import warnings

import numpy as np
import pytest
import torch

import coagents.comdp as comdp
from coagents.comdp import (
    FiniteMDP,
    TabularQ,
    action_values,
    augmented_mdp,
    augmented_return,
    best_deterministic_coagent,
    best_deterministic_pair,
    best_pair_via_comdp,
    combined_policy,
    conjugate_mdp,
    conjugate_return,
    discounted_state_distribution,
    evaluate_policy,
    expected_return,
    joint_return,
    one_hot_policy,
    policy_dynamics,
    policy_iteration,
    random_mdp,
    run_apca,
    state_distributions,
    u_only_agent_policy,
    uniform_return,
    value_iteration,
)
from coagents.comdp.apca_demo import main as demo_main

pytestmark = pytest.mark.usefixtures("single_threaded_torch")


S, A, U, K = 4, 2, 3, 3
MDP = random_mdp(S, A, branching=2, n_terminal=1, n_reward_values=K, seed=0)


def rows(shape, seed):
    """Random float64 distributions over the last axis (all entries > 0)."""
    x = torch.rand(shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    x = x + 0.1
    return x / x.sum(-1, keepdim=True)


PI, F, POLICY, PHI = rows((S, U, A), 1), rows((S, U), 2), rows((S, A), 3), rows((U, A), 4)


def rebuild(tol=1e-9, **changes):
    """MDP with some of P, d0, reward_probs replaced (R follows reward_probs)."""
    parts = {"P": MDP.P, "d0": MDP.d0, "reward_probs": MDP.reward_probs} | changes
    return FiniteMDP.from_reward_distribution(
        parts["P"],
        MDP.reward_values,
        parts["reward_probs"],
        parts["d0"],
        MDP.gamma,
        MDP.terminal,
        tol=tol,
    )


# name -> (argument name, a valid value, call(mdp, value), can its leading axis be checked?)
POLICY_ARGUMENTS = {
    "policy_dynamics": ("policy", POLICY, lambda m, x: policy_dynamics(m, x), True),
    "evaluate_policy": ("policy", POLICY, lambda m, x: evaluate_policy(m, x), True),
    "expected_return": ("policy", POLICY, lambda m, x: expected_return(m, x), True),
    "state_distributions": ("policy", POLICY, lambda m, x: state_distributions(m, x, 3), True),
    "discounted_state_distribution": (
        "policy",
        POLICY,
        lambda m, x: discounted_state_distribution(m, x),
        True,
    ),
    "combined_policy[pi]": ("pi", PI, lambda m, x: combined_policy(x, F, tol=m.tol), True),
    "combined_policy[f]": ("f", F, lambda m, x: combined_policy(PI, x, tol=m.tol), True),
    "conjugate_mdp": ("pi", PI, lambda m, x: conjugate_mdp(m, x), True),
    "conjugate_return": ("pi", PI, lambda m, x: conjugate_return(m, x, torch.zeros(S, U)), True),
    "best_deterministic_coagent": ("pi", PI, lambda m, x: best_deterministic_coagent(m, x), True),
    "augmented_mdp": ("f", F, lambda m, x: augmented_mdp(m, x), True),
    "augmented_return": (
        "f",
        F,
        lambda m, x: augmented_return(m, torch.zeros(S, U, A), x),
        True,
    ),
    "u_only_agent_policy": ("phi", PHI, lambda m, x: u_only_agent_policy(x, S, tol=m.tol), False),
    # the MDP's own tables (m: only its tol is used)
    "FiniteMDP[P]": ("P", MDP.P, lambda m, x: rebuild(m.tol, P=x), True),
    "FiniteMDP[d0]": ("d0", MDP.d0, lambda m, x: rebuild(m.tol, d0=x), True),
    "FiniteMDP[reward_probs]": (
        "reward_probs",
        MDP.reward_probs,
        lambda m, x: rebuild(m.tol, reward_probs=x),
        True,
    ),
}


def row_index(value):
    """The row the bad variants change: index 1 on every axis but the last (d0: its one row)."""
    return (1,) * (value.dim() - 1)


def spell(index, tail):
    return "[" + ", ".join([str(i) for i in index] + [tail]) + "]"


def bad(kind, value):
    """``value`` with one row spoiled (or, for "shape", its first axis one short)."""
    x = value.clone()
    r = row_index(value)
    if kind == "sum":
        x[r] = x[r] * 0.9
    elif kind == "negative":  # entry 0 becomes -0.25, the row still sums to 1
        x[r + (1,)] += x[r + (0,)] + 0.25
        x[r + (0,)] = -0.25
    elif kind == "nan":
        x[r + (0,)] = float("nan")
    elif kind == "shape":
        x = x[1:]
    return x


EXPECTED = {
    "sum": lambda name, r: re.escape(f"{name}{spell(r, ':')}") + r"( \([^)]*\))? sums to 0\.9",
    "negative": lambda name, r: re.escape(f"{name}{spell(r, '0')}") + r".* = -0\.25 is negative",
    "nan": lambda name, r: re.escape(f"{name}{spell(r, '0')} = nan is not finite"),
    # (combined_policy with pi one state short: the message is about f not matching pi)
    "shape": lambda name, r: rf"\b{name} must have shape|must have shape .* {name} of shape",
}


BAD_INPUTS = [
    (function, kind)
    for function, (_, _, _, leading_axis_checked) in POLICY_ARGUMENTS.items()
    for kind in EXPECTED
    if kind != "shape" or leading_axis_checked  # u_only_agent_policy: phi's sizes are free
]


@pytest.mark.parametrize(("function", "kind"), BAD_INPUTS)
def test_every_function_rejects_bad_distributions_naming_argument_and_row(function, kind):
    name, value, call, _ = POLICY_ARGUMENTS[function]
    call(MDP, value)  # the valid value passes
    with pytest.raises(ValueError, match=EXPECTED[kind](name, row_index(value))):
        call(MDP, bad(kind, value))


def test_row_errors_name_the_state_of_the_row():
    policy = POLICY.clone()
    policy[2] = torch.tensor([0.5, 0.6], dtype=torch.float64)
    with pytest.raises(
        ValueError,
        match=re.escape("policy[2, :] (s=2) sums to 1.1; it must sum to 1 (within 1e-09)"),
    ):
        evaluate_policy(MDP, policy)
    batch = torch.stack([POLICY, policy])  # [2, S, A]: the batch index is in the index too
    with pytest.raises(ValueError, match=re.escape("policy[1, 2, :] (s=2) sums to 1.1")):
        expected_return(MDP, batch)
    pi = PI.clone()
    pi[3, 1, 0] = -0.1
    with pytest.raises(
        ValueError, match=re.escape("pi[3, 1, 0] (s=3, u=1, a=0) = -0.1 is negative")
    ):
        combined_policy(pi, F)
    P = MDP.P.clone()
    P[0, 1] *= 2
    with pytest.raises(ValueError, match=re.escape("P[0, 1, :] (s=0, a=1) sums to 2;")):
        rebuild(P=P)


def test_combined_policy_shape_mismatch_names_both_shapes():
    with pytest.raises(
        ValueError,
        match=re.escape(
            "combined_policy: f must have shape [S, U] = [4, 3] to match pi of shape "
            "[S, U, A] = [4, 3, 2], got f of shape [4, 2]"
        ),
    ):
        combined_policy(PI, F[:, :2])
    with pytest.raises(
        ValueError, match=re.escape("pi must have shape [S, U, A] = [S, U, A], got [4, 3]")
    ):
        combined_policy(PI[..., 0], F)


def float32_normalised(value):
    """``value`` normalised in float32 (as a float32 network's softmax would be)."""
    x = value.to(torch.float32)
    return x / x.sum(-1, keepdim=True)


@pytest.mark.parametrize("function", list(POLICY_ARGUMENTS))
def test_every_function_accepts_float32_normalised_rows(function):
    """Rows normalised in float32 are off by up to ~1e-7 in float64, more than the default
    tol = 1e-9; they are accepted at float32 rounding and renormalised, so the result
    is the one for the same table normalised in float64."""
    name, value, call, _ = POLICY_ARGUMENTS[function]
    x32 = float32_normalised(value)
    off = (x32.double().sum(-1) - 1).abs().max()
    assert off > 1e-9  # the default tolerance alone would reject it
    x64 = x32.double() / x32.double().sum(-1, keepdim=True)
    got, want = call(MDP, x32), call(MDP, x64)
    for a, b in zip(flatten(got), flatten(want), strict=True):
        assert torch.allclose(a, b, atol=1e-13, rtol=0), function


def flatten(result):
    """The tensors in a result (a tensor, tuple, FiniteMDP or BestPair-like value)."""
    if isinstance(result, torch.Tensor):
        return [result.double()]
    if isinstance(result, tuple):
        return [t for r in result for t in flatten(r)]
    if isinstance(result, float):
        return [torch.tensor(result, dtype=torch.float64)]
    if dataclasses.is_dataclass(result):
        return [t for f in dataclasses.fields(result) for t in flatten(getattr(result, f.name))]
    return []


def test_float32_rounding_is_a_floor_not_a_licence():
    """Rows off by more than float32 rounding are rejected even in float32."""
    x = float32_normalised(POLICY)
    x[1] = x[1] * (1 + 1e-5)
    with pytest.raises(ValueError, match=re.escape("policy[1, :] (s=1) sums to 1.00001")):
        evaluate_policy(MDP, x)


@pytest.mark.parametrize("function", list(POLICY_ARGUMENTS))
def test_every_check_honours_the_mdps_tol(function):
    """A float64 row off by 5e-7: rejected under tol = 1e-9 (the message says so),
    accepted under tol = 1e-6 (the MDP's tol; combined_policy and u_only_agent_policy
    take it as an argument) and renormalised: the result is that of the exact row."""
    name, value, call, _ = POLICY_ARGUMENTS[function]
    x = value.clone()
    x[row_index(value)] *= 1 + 5e-7
    with pytest.raises(ValueError, match=re.escape("(within 1e-09)")):
        call(MDP, x)
    loose = dataclasses.replace(MDP, tol=1e-6)
    for a, b in zip(flatten(call(loose, x)), flatten(call(loose, value)), strict=True):
        assert torch.allclose(a, b, atol=1e-13, rtol=0), function


def test_tolerances_do_not_add_up_along_constructions():
    """P and pi each off by 8e-7 under tol = 1e-6: P^C would be off by 1.6e-6 if the
    errors were carried; they are renormalised away, so M^C, M^A and M^A of M^C build
    and are stochastic to float64 rounding."""
    P = MDP.P.clone()
    P[:-1] *= 1 + 8e-7
    mdp = FiniteMDP(P, MDP.R, MDP.d0, MDP.gamma, MDP.terminal, tol=1e-6)
    pi = PI * (1 + 8e-7)
    m_c = conjugate_mdp(mdp, pi)
    m_ac = augmented_mdp(m_c, rows((S, 2), 7) * (1 + 8e-7))
    for m in (mdp, m_c, m_ac):
        assert (m.P.sum(-1) - 1).abs().max() < 1e-15
        assert abs(float(m.d0.sum()) - 1) < 1e-15


def test_replacing_R_keeps_the_reward_flow_right():
    """A plain MDP stores no PR, so dataclasses.replace with a new R reads the new R;
    a CoMDP's PR is checked against the new R (a clear error, not a silent mix)."""
    R = MDP.R + 1.0
    other = dataclasses.replace(MDP, R=R, reward_values=None, reward_probs=None)
    assert MDP.PR is None
    assert torch.allclose(other.weighted_R, MDP.P * R, atol=1e-15, rtol=0)
    m_c = conjugate_mdp(MDP, PI)
    assert m_c.PR is not None
    with pytest.raises(ValueError, match=re.escape("pass PR=None too")):
        dataclasses.replace(m_c, R=m_c.R + 1.0, reward_values=None, reward_probs=None)
    fresh = dataclasses.replace(m_c, R=m_c.R + 1.0, reward_values=None, reward_probs=None, PR=None)
    assert torch.allclose(fresh.weighted_R, m_c.P * (m_c.R + 1.0), atol=1e-15, rtol=0)


def test_zero_rows_are_not_terminal_states():
    P = MDP.P.clone()
    P[3] = 0.0  # state 3 is terminal: a zero row is not how to say so
    with pytest.raises(
        ValueError,
        match=re.escape(
            "P[3, 0, :] (s=3, a=0) sums to 0; it must sum to 1 (within 1e-09); a terminal state "
            "is not a row of zeros: give it a self-loop (P[s, a, s] = 1) and mark it in terminal"
        ),
    ):
        FiniteMDP(P, MDP.R, MDP.d0, MDP.gamma, MDP.terminal)


def test_terminal_states_are_zero_reward_self_loops():
    """Whatever a terminal row holds, V = 0 there and the discounted distribution keeps
    the geometric tail of ended episodes on the terminal state (it sums to 1/(1-gamma))."""
    mdp = random_mdp(4, 2, n_terminal=1, seed=2)
    R = mdp.R.clone()
    R[3] = 7.0
    with_reward = FiniteMDP(mdp.P, R, mdp.d0, mdp.gamma, mdp.terminal)
    V = evaluate_policy(with_reward, POLICY)
    assert V[3] == 0 and torch.allclose(V, evaluate_policy(mdp, POLICY), atol=1e-14, rtol=0)
    d = discounted_state_distribution(mdp, POLICY)
    assert float(d.sum()) == pytest.approx(1 / (1 - mdp.gamma), abs=1e-12) and d[3] > 1


# ----- MDPs and discounts -----------------------------------------------------------------


MDP_FUNCTIONS = {
    "policy_dynamics": lambda m: policy_dynamics(m, POLICY),
    "evaluate_policy": lambda m: evaluate_policy(m, POLICY),
    "expected_return": lambda m: expected_return(m, POLICY),
    "state_distributions": lambda m: state_distributions(m, POLICY, 2),
    "discounted_state_distribution": lambda m: discounted_state_distribution(m, POLICY),
    "action_values": lambda m: action_values(m, torch.zeros(S)),
    "value_iteration": value_iteration,
    "policy_iteration": policy_iteration,
    "augmented_mdp": lambda m: augmented_mdp(m, F),
    "conjugate_mdp": lambda m: conjugate_mdp(m, PI),
    "joint_return": lambda m: joint_return(m, torch.zeros(S, U, A), torch.zeros(S, U)),
    "augmented_return": lambda m: augmented_return(m, torch.zeros(S, U, A), F),
    "conjugate_return": lambda m: conjugate_return(m, PI, torch.zeros(S, U)),
    "best_deterministic_coagent": lambda m: best_deterministic_coagent(m, PI),
    "best_deterministic_pair": lambda m: best_deterministic_pair(m, 2),
    "best_pair_via_comdp": lambda m: best_pair_via_comdp(m, 2),
    "uniform_return": uniform_return,
    "run_apca": lambda m: run_apca(m, n_codes=2, k=1, steps=5),
}


@pytest.mark.parametrize("function", list(MDP_FUNCTIONS))
def test_every_function_taking_an_mdp_rejects_a_non_mdp(function):
    MDP_FUNCTIONS[function](MDP)  # the real MDP passes
    with pytest.raises(TypeError, match=re.escape("mdp must be a FiniteMDP, got dict")):
        MDP_FUNCTIONS[function]({"P": MDP.P})


def public_functions_taking(parameter):
    out = set()
    for name in comdp.__all__:
        obj = getattr(comdp, name)
        if inspect.isfunction(obj) and parameter in inspect.signature(obj).parameters:
            out.add(name)
    return out


def test_the_lists_cover_every_public_function():
    """Adding a public function that takes an MDP or a policy without listing it here fails."""
    assert public_functions_taking("mdp") == set(MDP_FUNCTIONS)
    covered = {f.split("[")[0] for f in POLICY_ARGUMENTS}
    for parameter in ("pi", "f", "policy", "phi"):
        assert public_functions_taking(parameter) <= covered, parameter


@pytest.mark.parametrize("gamma", [1.0, 1.5, -0.1, float("nan"), "0.9x", "0.9", False, True])
def test_gamma_outside_0_1_is_rejected_everywhere(gamma):
    message = "gamma must be"
    if type(gamma) is float and gamma == 1.0:
        message = "gamma must be in [0, 1), got 1.0 (gamma = 1 is not supported"
    with pytest.raises(ValueError, match=re.escape(message)):
        FiniteMDP(MDP.P, MDP.R, MDP.d0, gamma, MDP.terminal)
    with pytest.raises(ValueError, match=re.escape(message)):
        dataclasses.replace(MDP, gamma=gamma)
    with pytest.raises(ValueError, match=re.escape(message)):
        random_mdp(3, 2, gamma=gamma)


def test_gamma_1_would_be_singular():
    """Why gamma = 1 is refused: I - P_pi is singular (its rows sum to 0), e.g. here."""
    P, _ = policy_dynamics(MDP, POLICY)
    assert torch.linalg.matrix_rank(torch.eye(S, dtype=torch.float64) - P) < S


def test_the_command_reports_bad_arguments_as_usage_errors(capsys):
    for argv, message in [
        (["--gamma", "1"], "gamma must be in [0, 1), got 1.0"),
        (["--codes", "0"], "argument --codes: must be an integer >= 1, got 0"),
        (["--states", "3", "--terminal", "3"], "n_terminal must be in [0, n_states)"),
    ]:
        with pytest.raises(SystemExit) as exit_info:
            demo_main([*argv, "--steps", "10", "--runs", "1"])
        assert exit_info.value.code == 2
        assert message in capsys.readouterr().err


def test_tabular_learner_checks_its_discount_and_sizes():
    rng = np.random.default_rng(0)
    TabularQ(2, 2, gamma=1.0, rng=rng)  # a sampled episodic learner may use gamma = 1
    with pytest.raises(ValueError, match=re.escape("gamma must be in [0, 1], got 1.5")):
        TabularQ(2, 2, gamma=1.5, rng=rng)
    with pytest.raises(ValueError, match=re.escape("n_actions must be an integer >= 1, got 0")):
        TabularQ(2, 0, gamma=0.9, rng=rng)


# ----- other arguments -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda: one_hot_policy(torch.tensor([0, 2, 1]), 2),
            "actions[1] = 2 is not an action in [0, 2)",
        ),
        (lambda: one_hot_policy(torch.tensor([0.0, 1.0]), 2), "actions must be an integer tensor"),
        (lambda: one_hot_policy(torch.tensor([0, 1]), 0), "n_actions must be an integer >= 1"),
        (lambda: u_only_agent_policy(PHI, 0), "n_states must be an integer >= 1, got 0"),
        (lambda: state_distributions(MDP, POLICY, -1), "n_steps must be an integer >= 0, got -1"),
        (lambda: state_distributions(MDP, POLICY[None], 2), "policy must have shape [S, A]"),
        (lambda: value_iteration(MDP, tol=0.0), "tol must be > 0, got 0.0"),
        (lambda: policy_iteration(MDP, max_iter=0), "max_iter must be an integer >= 1, got 0"),
        (lambda: action_values(MDP, torch.zeros(S + 1)), "V must have shape [..., S] = [..., 4]"),
        (
            lambda: joint_return(MDP, torch.zeros(S, U, A), torch.zeros(S, U + 1)),
            "theta_c must have shape [S, U] = [4, 3], got [4, 4]",
        ),
        (
            lambda: joint_return(MDP, torch.zeros(S, U, A + 1), torch.zeros(S, U)),
            "theta must have shape [S, U, A] = [4, U, 2], got [4, 3, 3]",
        ),
        (
            lambda: joint_return(MDP, torch.full((S, U, A), float("nan")), torch.zeros(S, U)),
            "theta[0, 0, 0] = nan is not a valid logit",
        ),
        (lambda: best_deterministic_pair(MDP, 0), "n_codes must be an integer >= 1, got 0"),
        (lambda: run_apca(MDP, n_codes=2, k=-1, steps=5), "APCA k must be an integer >= 0"),
        (lambda: FiniteMDP(MDP.P, MDP.R, MDP.d0, 0.9, tol=-1.0), "tol must be a number in [0, 1)"),
        # (a tol of 1 or more passed rows summing to 2, and renormalised them)
        (lambda: FiniteMDP(MDP.P, MDP.R, MDP.d0, 0.9, tol=1.0), "tol must be a number in [0, 1)"),
        (lambda: FiniteMDP(MDP.P, MDP.R, MDP.d0, 0.9, tol="0.1"), "tol must be a number in [0, 1)"),
        (
            lambda: FiniteMDP(MDP.P, MDP.R, MDP.d0, 0.9, PR=MDP.weighted_R + 1e-3),
            "PR[0, 0, 0] = ",
        ),
    ],
)
def test_other_arguments_get_clear_errors(call, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        call()


# ----- rounding floors and input precision ----------------------------------------------


def test_python_floats_are_read_as_float64_not_rounded_to_float32():
    # torch.as_tensor makes a list of Python floats float32: P, R and d0 lost ~1e-8 and
    # V ~2e-7, and a list row off by 1e-7 passed under the float32 floor despite tol=1e-9
    listed = FiniteMDP(MDP.P.tolist(), MDP.R.tolist(), MDP.d0.tolist(), MDP.gamma, MDP.terminal)
    for field in ("P", "R", "d0"):
        assert torch.equal(getattr(listed, field), getattr(MDP, field)), field
    assert torch.equal(evaluate_policy(MDP, POLICY.tolist()), evaluate_policy(MDP, POLICY))
    with pytest.raises(ValueError, match=re.escape("policy[0, :] (s=0) sums to 1.0000001")):
        evaluate_policy(MDP, [[0.5, 0.5 + 1e-7]] * S)


@pytest.mark.parametrize("tol", [0.0, 1e-17])
def test_tol_0_constructions_do_not_fail_on_their_own_rounding(tol):
    # "R is the mean" and "PR = P R" had no rounding floor: with tol = 0 conjugate_mdp and
    # augmented_mdp refused their own output ("PR[0, 0, 3] = -0.2233 but P * R there is -0.2233")
    for base in (MDP, random_mdp(5, 3, seed=0)):  # with and without a reward distribution
        m = dataclasses.replace(base, tol=tol)
        n, a = m.n_states, m.n_actions
        m_c = conjugate_mdp(m, rows((n, U, a), 5))
        m_a = augmented_mdp(m, rows((n, U), 6))
        conjugate_mdp(m_a, rows((n * U, 2, a), 7))  # M^C of M^A: a PR built from a PR
        assert m_c.tol == m_a.tol == tol
    with pytest.raises(ValueError, match=re.escape("PR[0, 0, 0] = ")):  # still a floor
        FiniteMDP(MDP.P, MDP.R, MDP.d0, 0.9, tol=0.0, PR=MDP.weighted_R + 1e-12)


def test_float32_reward_distribution_with_its_float32_mean_is_accepted():
    values, probs = MDP.reward_values.float(), MDP.reward_probs.float()
    m = FiniteMDP(MDP.P.float(), probs @ values, MDP.d0.float(), 0.9, MDP.terminal, values, probs)
    assert (m.R - MDP.R).abs().max() < 1e-6
    with pytest.raises(ValueError, match="R must be the expected reward"):  # a floor, not a licence
        FiniteMDP(MDP.P, probs @ values + 1e-5, MDP.d0, 0.9, MDP.terminal, values, probs)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        # random_mdp's sizes (were: a TypeError from torch.zeros, a torch RuntimeError,
        # a message about n_terminal for n_states = 0, and n_reward_values = -1 accepted)
        (lambda: random_mdp(2.5, 2), "n_states must be an integer >= 1, got 2.5"),
        (lambda: random_mdp(0, 2), "n_states must be an integer >= 1, got 0"),
        (lambda: random_mdp(3, -1), "n_actions must be an integer >= 1, got -1"),
        (lambda: random_mdp(3, 2, n_reward_values=-1), "n_reward_values must be an integer >= 0"),
        (lambda: random_mdp(3, 2, n_terminal=-1), "n_terminal must be an integer >= 0, got -1"),
        (lambda: random_mdp(3, 2, seed=0.5), "seed must be an integer"),
        # an agent with no codes (was: "P must have at least one state and one action", of M^C)
        (lambda: conjugate_mdp(MDP, torch.zeros(S, 0, A)), "pi must have every size in [S, U, A]"),
        (lambda: augmented_mdp(MDP, torch.zeros(S, 0)), "f must have every size in [S, U] >= 1"),
        # a row of -inf logits (was: "pi[0, 0, 0] = nan is not finite", an internal name)
        (
            lambda: joint_return(MDP, torch.full((S, U, A), -float("inf")), torch.zeros(S, U)),
            "theta[0, 0, :] is all -inf",
        ),
        (
            lambda: conjugate_return(MDP, PI, torch.full((S, U), -float("inf"))),
            "theta_c[0, :] is all -inf",
        ),
    ],
)
def test_sizes_and_logit_rows_get_clear_errors(call, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        call()


def _two_state_chain(gamma, terminal=None):
    """s0 <-> s1 forever (or into an absorbing s2 with ``terminal``), reward 1 on leaving s0."""
    P = torch.zeros(3, 1, 3, dtype=torch.float64)
    P[0, 0, :2] = torch.tensor([0.7, 0.3], dtype=torch.float64)
    P[1, 0, :2] = torch.tensor([0.6, 0.4], dtype=torch.float64)
    if terminal:
        P[1, 0] = torch.tensor([0.25, 0.25, 0.5], dtype=torch.float64)
    P[2, 0, 2] = 1.0
    R = torch.zeros(3, 1, 3, dtype=torch.float64)
    R[0, 0, 1] = 1.0
    return FiniteMDP(P, R, [1.0, 0.0, 0.0], gamma, torch.tensor([False, False, bool(terminal)]))


def test_ill_conditioned_solves_near_gamma_1_warn():
    # gamma just below 1 with no termination: I - gamma P_pi has condition ~2 / (1 - gamma);
    # at gamma = 1 - 1e-16 V came back 33% off (and d summed to half of 1 / (1 - gamma)), silently
    policy = torch.ones(3, 1, dtype=torch.float64)
    for function in (evaluate_policy, discounted_state_distribution, expected_return):
        with pytest.warns(RuntimeWarning, match="ill-conditioned .* relative error up to ~"):
            function(_two_state_chain(1 - 1e-12), policy)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        evaluate_policy(_two_state_chain(1 - 1e-6), policy)  # about 1e-11 off: no warning
        # with termination the live block is well conditioned at any gamma < 1
        near_one = float(np.nextafter(1.0, 0.0))
        V = evaluate_policy(_two_state_chain(near_one, terminal=True), policy)
        d = discounted_state_distribution(_two_state_chain(near_one, terminal=True), policy)
    assert V[2] == 0 and float(d.sum()) == pytest.approx(1 / (1 - near_one), rel=1e-9)
