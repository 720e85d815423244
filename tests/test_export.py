"""One trial out of a run, saved and loaded back as a greedy policy (issue 13.5, H2's side)."""

from __future__ import annotations

import io
import os

import numpy as np
import pytest
import torch
from gymnasium import spaces

from coagents.checkpoint import checksum, load_checkpoint
from coagents.errors import CheckpointError, ConfigError
from coagents.export import FORMAT, export_trial, load_policy, main
from coagents.network import CoagentNetwork
from coagents.resume import load_saved_config
from tests.helpers import TouchPayload, train

TRIALS = 4


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    run = tmp_path_factory.mktemp("export") / "run"
    train("env=cartpole", f"trainer.trials={TRIALS}", "trainer.episodes=3",
          "logger.progress=false", f"hydra.run.dir={run}")  # fmt: skip
    return run


def test_the_cli_writes_a_policy_file_that_loads_without_code(run, tmp_path):
    out = main([str(run), "--trial", "2", "--out", str(tmp_path / "policy.pt")])
    data = torch.load(out, weights_only=True)
    assert data["format"] == FORMAT and data["source"]["trial"] == 2
    assert data["learner_config"]["_target_"] == "coagents.generic.GenericNetwork"
    policy = load_policy(out)
    assert isinstance(policy, CoagentNetwork) and policy.batch_size == 1
    assert not policy.training  # greedy mode
    # its weights are trial 2's
    saved = load_checkpoint(run)["learner"]
    weights = [k for k in policy.state_dict() if k.endswith("weight")]
    assert weights
    for key in weights:
        assert torch.equal(policy.state_dict()[key], saved[key][2:3]), key
    action = policy.act(torch.zeros(1, 4))
    assert action.shape[0] == 1


def test_a_bad_trial_or_a_damaged_file_gives_one_line(run, tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main([str(run), "--trial", str(TRIALS), "--out", str(tmp_path / "p.pt")])
    assert info.value.code == 2
    assert f"--trial {TRIALS}: the run has trials 0..{TRIALS - 1}" in capsys.readouterr().err
    path = export_trial(run, 0, tmp_path / "p.pt")
    weight = torch.load(path, weights_only=True)["state"]["nodes.agent.weight"]
    data = bytearray(path.read_bytes())
    at = data.find(weight.flatten()[:4].numpy().tobytes())
    assert at > 0
    data[at + 2] ^= 0xFF  # a flipped bit inside the agent's weights
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError):
        load_policy(path)


def test_a_policy_file_naming_another_target_is_refused(run, tmp_path):
    path = export_trial(run, 1, tmp_path / "p.pt")
    data = torch.load(path, weights_only=True)
    data["learner_config"] = {"_target_": "torch.load", "f": "evil.pt", "weights_only": False}
    body = {k: v for k, v in data.items() if k not in ("format", "version", "checksum")}
    data["checksum"] = checksum(body)
    buffer = io.BytesIO()
    torch.save(data, buffer)
    path.write_bytes(buffer.getvalue())
    with pytest.raises(ConfigError, match="learner_config|network._target_: 'torch.load'"):
        load_policy(path)


@pytest.mark.skipif(
    not hasattr(CoagentNetwork, "trial"), reason="needs CoagentNetwork.trial and greedy eval (H1)"
)
def test_the_exported_trial_acts_greedily_as_it_did_inside_the_run(run, tmp_path):
    from coagents.experiment import build_env, build_learner

    trial = 2
    policy = load_policy(export_trial(run, trial, tmp_path / "p.pt"))
    cfg = load_saved_config(run)
    cfg.trainer.resume = None
    env = build_env(cfg)
    inside = build_learner(cfg, env)
    inside.load_state_dict(load_checkpoint(run)["learner"])
    inside.eval()
    obs = env.reset(seed=11)
    for _ in range(30):
        together = inside.act(obs)
        alone = policy.act(obs[trial : trial + 1])
        assert torch.equal(together[trial : trial + 1], alone)
        obs = env.step(together)[0]
    env.close()


def test_a_policy_file_holding_a_pickle_is_refused_in_our_words(tmp_path):
    """Issue 10: torch's advice to reload with weights_only=False was quoted, cut short."""
    marker, path = tmp_path / "PWNED", tmp_path / "p.pt"
    torch.save({"format": "coagents-policy", "state": TouchPayload(marker)}, path)
    with pytest.raises(CheckpointError) as info:
        load_policy(path)
    assert str(info.value) == (
        f"{path} holds objects ({os.system.__module__}.system) that a weights-only load refuses; "
        "it was not loaded (nothing in it ran), and it is not safe to load with "
        "weights_only=False unless you made the file yourself"
    )
    assert not marker.exists()


@pytest.mark.parametrize(
    "space",
    [
        spaces.Box(np.float32([-1, 0]), np.float32([1, np.inf]), dtype=np.float32),
        spaces.Discrete(4, start=-2),
        spaces.MultiBinary([2, 3]),
        spaces.MultiDiscrete([2, 5], start=[1, -2]),  # (its start was dropped)
    ],
)
def test_a_policy_file_keeps_its_spaces_whole(space):
    from coagents.export import space_from_dict, space_to_dict

    again = space_from_dict(space_to_dict(space))
    assert again == space and type(again) is type(space)


def test_a_directory_that_is_not_a_run_is_one_line_saying_what_it_is(run, tmp_path, capsys):
    sweep = tmp_path / "sweep"
    (sweep / "0-seed=0" / ".hydra").mkdir(parents=True)
    (sweep / "0-seed=0" / ".hydra" / "config.yaml").write_text("seed: 0\n")
    for path, says in [
        (sweep, f"{sweep} is not a run but holds 1 (a multirun directory?): export one of them, "
         f"e.g. {sweep / '0-seed=0'}"),
        (tmp_path / "nowhere", f"{tmp_path / 'nowhere'}: no such run directory"),
        (tmp_path, f"{tmp_path} is not a run directory (no .hydra/config.yaml"),
    ]:  # fmt: skip
        with pytest.raises(SystemExit) as info:
            main([str(path), "--out", str(tmp_path / "p.pt")])
        assert info.value.code == 2
        (line,) = capsys.readouterr().err.splitlines()
        assert line.startswith(f"[export] {says}") and "resumed" not in line, line
    assert not (tmp_path / "p.pt").exists()


@pytest.mark.parametrize("cls", ["KohlStone", "NaturalActorCritic"])
def test_a_baseline_s_trial_is_its_rows_of_every_batched_tensor(cls):
    """A learner without ``trial(i)`` (the baselines) is taken out row by row: every tensor
    of the one-trial learner's state is row ``i`` of the batched one's (``[1, ...]``), a
    tensor without the batch dimension is kept whole, and the greedy action is row ``i``'s.
    Three replicas driven apart on the short corridor make every row differ."""
    import coagents.baselines as baselines
    from coagents.export import one_trial
    from tests.toy_envs import ShortCorridor, run

    kwargs = {"KohlStone": dict(t=2, empty_zero_group="difference"),
              "NaturalActorCritic": dict(update_every=5, flush_every=4)}[cls]  # fmt: skip

    def build(batch):
        learner = getattr(baselines, cls)(basis="fourier:1", **kwargs)
        space = ShortCorridor.observation_space, ShortCorridor.action_space
        return learner.setup(*space, batch_size=batch, seed=batch)

    learner = run(build(3), ShortCorridor(3), 41)
    state = learner.state_dict()
    weight = state["nodes.policy.weight"]
    assert not torch.equal(weight[1], weight[2])  # (the rows did move apart)
    single = one_trial(learner, 2, lambda: build(1)).state_dict()
    assert set(single) == set(state)
    for key, value in state.items():
        if not isinstance(value, torch.Tensor):
            continue
        if value.dim() and value.shape[0] == 3:
            assert torch.equal(single[key], value[2:3]), key
        else:
            assert torch.equal(single[key], value), key  # (e.g. NAC's scalar buffer count)
    obs = torch.tensor([[0.3]]).expand(3, 1)
    learner.eval()
    policy = one_trial(learner, 2, lambda: build(1)).eval()
    assert torch.equal(policy.act(obs[2:3]), learner.act(obs)[2:3])


def test_a_shared_tensor_whose_first_size_equals_the_trials_is_taken_whole():
    """A tensor is cut to the trial's row only where the one-trial learner's is ``[1, ...]``:
    any tensor whose first size equalled the number of trials was cut (a K&S or NAC run of
    5,056 trials would have cut its generator's 5,056-byte state)."""
    from coagents.export import one_trial

    class Learner(torch.nn.Module):
        def __init__(self, batch: int) -> None:
            super().__init__()
            self.batch_size = batch
            self.register_buffer("per_trial", torch.arange(batch * 2.0).reshape(batch, 2))
            self.register_buffer("shared", torch.arange(12.0).reshape(4, 3))  # not per trial

    batched = Learner(4)
    single = one_trial(batched, 2, lambda: Learner(1)).state_dict()
    assert torch.equal(single["per_trial"], torch.tensor([[4.0, 5.0]]))
    assert torch.equal(single["shared"], torch.arange(12.0).reshape(4, 3))
