"""Tabular learners, Algorithm 1 on a sampled finite MDP, and the command."""

import subprocess
import sys

import numpy as np
import pytest

from coagents.comdp import TabularQ, best_deterministic_pair, random_mdp, run_apca
from coagents.comdp.apca_demo import main

pytestmark = pytest.mark.usefixtures("single_threaded_torch")


def learner(rule, **kw):
    return TabularQ(3, 2, gamma=0.5, rng=np.random.default_rng(0), alpha=0.5, rule=rule, **kw)


def test_q_learning_and_sarsa_targets():
    for rule, expected in [("q-learning", 0.5 * (1 + 0.5 * 4.0)), ("sarsa", 0.5 * (1 + 0.5 * 2.0))]:
        q = learner(rule, init_scale=0.0)
        q.q[2] = [2.0, 4.0]
        q.update(0, 1, 1.0, 2, 0, done=False)
        assert q.q[0][1] == pytest.approx(expected)
        q.update(1, 0, 3.0, 2, 0, done=True)  # terminal: no bootstrap
        assert q.q[1][0] == pytest.approx(1.5)


def test_epsilon_greedy_and_initial_table():
    q = learner("q-learning", epsilon=0.0)
    assert max(max(row) for row in q.q) < 1e-6  # small random initial values
    q.q[1] = [0.0, 1.0]
    assert all(q.act(1) == 1 for _ in range(20))
    explorer = learner("q-learning", epsilon=1.0)
    assert {explorer.act(0) for _ in range(50)} == {0, 1}
    with pytest.raises(ValueError, match="rule must be one of"):
        learner("watkins")


DEMO = {"n_codes": 2, "steps": 200_000, "alpha": 0.03}


@pytest.fixture(scope="module")
def demo_mdp():
    """The command's default MDP: S=10 (1 terminal), A=4, U=2, the agent sees only u."""
    mdp = random_mdp(10, 4, branching=3, n_terminal=1, seed=0)
    return mdp, best_deterministic_pair(mdp, 2).J


def test_schedule_decides_who_learns():
    mdp = random_mdp(5, 2, branching=2, n_terminal=1, seed=0)
    for k, agent, coagent in [(0, 1000, 1000), (1, 500, 500), (10, 500, 500), (300, 600, 400)]:
        r = run_apca(mdp, n_codes=2, k=k, steps=1000, seed=0)
        assert (r.agent_updates, r.coagent_updates) == (agent, coagent)
    frozen = run_apca(mdp, n_codes=2, k=1001, steps=1000, seed=0)
    assert (frozen.agent_updates, frozen.coagent_updates) == (1000, 0)
    assert frozen.coagent_q.max() < 1e-6  # the coagent's table was never touched


def test_run_needs_a_non_terminal_start():
    mdp = random_mdp(4, 2, n_terminal=1, seed=0)
    stuck = type(mdp)(mdp.P, mdp.R, [0.0, 0.0, 0.0, 1.0], mdp.gamma, mdp.terminal)
    with pytest.raises(ValueError, match="d0 puts no mass on non-terminal states"):
        run_apca(stuck, n_codes=2, k=0, steps=10)


def test_runs_are_reproducible():
    mdp = random_mdp(5, 2, branching=2, n_terminal=1, n_reward_values=3, seed=1)
    a = run_apca(mdp, n_codes=2, k=0, steps=3000, seed=4, rule="sarsa")
    b = run_apca(mdp, n_codes=2, k=0, steps=3000, seed=4, rule="sarsa")
    assert a.J == b.J and (a.agent_q == b.agent_q).all()
    c = run_apca(mdp, n_codes=2, k=0, steps=3000, seed=5, rule="sarsa")
    assert not (a.agent_q == c.agent_q).all()


@pytest.mark.parametrize("k", [0, 1])
def test_apca_reaches_near_the_best_pair(demo_mdp, k):
    """Learning seed 0, 200k steps: within 0.2 of the best deterministic pair's J (3.803).

    Over learning seeds 0..99 this margin was met by 98/100 runs for k = 0 and
    98/100 for k = 1 (the misses ended at J = 0.24 and 0.98 for k = 0, 1.02 and 2.82 for k = 1;
    all the others at 3.803 or 3.622), so another fixed
    seed would fail this test with probability about 2%. The uniformly random
    policy has J = -0.756 here. Reproduce the rates with
    ``python -m coagents.comdp --runs 100 --k 0 1 inf`` (docs/comdp.md).
    """
    mdp, best = demo_mdp
    r = run_apca(mdp, k=k, seed=0, **DEMO)
    assert r.J - best >= -0.2


def test_the_coagent_must_learn(demo_mdp):
    """With k > steps the coagent never learns (APCA(inf)'s first phase): J stays far below.

    Over seeds 0..99, 99/100 such runs ended more than 0.5 below the best.
    """
    mdp, best = demo_mdp
    r = run_apca(mdp, k=DEMO["steps"] + 1, seed=0, **DEMO)
    assert r.coagent_updates == 0 and r.J - best < -0.5


def test_command_help_and_small_run(capsys):
    out = subprocess.run(
        [sys.executable, "-m", "coagents.comdp", "--help"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "--mdp-seed" in out and "--k" in out and "--steps" in out
    assert main(["--states", "5", "--steps", "2000", "--runs", "2", "--k", "0", "inf"]) == 0
    table = capsys.readouterr().out
    assert "best deterministic (phi, f)" in table and "inf(2001)" in table


def test_command_example(capsys):
    assert main(["--example"]) == 0
    out = capsys.readouterr().out
    assert "0/0 -> R^C := 0" in out and "J = 2.1774" in out
