"""The training loop: Algorithm 1 over a batch of independent trials, for any task.

``B`` trials run side by side as the batch dimension of the environment and of
every learner tensor (:class:`~coagents.vector_env.TorchVectorEnv` and the
learner protocol of :mod:`coagents.learner`). Each trial keeps its own episode
counter and its own record; a trial that has finished its episodes, failed,
or spent its step budget is frozen (``learn(mask=...)``) while the others go
on, and the run ends when every trial has stopped.

The trainer knows no task: the return and the episode length are recorded for
every task, and whatever else a task wants (per-step ``info`` values, values
at each episode's start, pictures, model statistics, labels) comes from its
task hook (:mod:`coagents.task`; the paper's case study has :mod:`envs.task`).

Step caps (all optional):

- ``episode_step_cap``: the environment truncates an episode at this length
  (the row says ``terminated: false``) and the trial goes on; it takes the place
  of a Gymnasium id's registered limit, which it may lengthen (``None``: that limit);
- ``failure_steps``: the paper's failure rule: a trial whose current episode
  reaches this length is stopped and recorded as failed (the paper stopped
  NAC trials after 1,000,000 steps without finishing an episode);
- ``trial_step_cap``: a trial that has taken this many steps in all stops
  (status ``step_cap``).

A trial stopped by either of the last two leaves an episode in progress; it is
written as a **censored** row (``"censored": true``, ``terminated: false``,
its length and return so far: lower bounds of what the episode would have
taken) so that no tail is silently dropped. Every other row has
``"censored": false``.

Evaluation (``eval_every > 0``): every ``eval_every`` episodes of the slowest
trial, and once at the end, each trial runs ``eval_episodes`` episodes in
greedy mode (a deep copy of the learner with ``train(False)``: it does not
learn) on its copy of a separate evaluation environment, reset with a fixed
seed (``seed + EVAL_SEED_OFFSET``) every time, so every evaluation starts
from the same states (common random numbers across evaluation points). The
training stream is untouched: the learner, its generators and the training
env are not used, and torch's and numpy's global generators are restored
after each evaluation. Episodes are cut at ``eval_step_cap`` steps (censored
rows). Rows go to ``eval/metrics.jsonl`` (columns as in ``metrics.jsonl``,
plus ``round`` and ``train_episodes``; no TD errors), means to TensorBoard
under ``eval/``.

The divergence guard stops the run (:class:`DivergenceError`) on a non-finite
learning signal (checked every step, as before) and on a non-finite parameter
or state tensor of the learner, checked every ``param_check_every`` steps,
before every checkpoint and at the end; a checkpoint is therefore never
written from a diverged learner.

Outputs in the run directory: ``metrics.jsonl`` (one row per episode, see
:mod:`coagents.metrics`), ``eval/metrics.jsonl``, ``task.json`` (the task's
labels, for plots), TensorBoard events under ``tb/``, ``checkpoint.pt``
(every ``checkpoint_every`` episodes of the slowest trial, on stop requests
and at the end, written atomically) and ``summary.json`` (at the end, also
when stopped early or diverged; written before the final logging, which can
never prevent it).

Resuming (``resume=True`` with the run directory of a checkpoint) restores the
learner, the environment, every counter and random generator, truncates the
metrics tables to their length at the checkpoint and tells TensorBoard to drop
events after the checkpoint's step, so the resumed run continues exactly as an
uninterrupted one. With a larger ``episodes`` than the checkpoint's, trials
that were done only because they had reached the old count run again: their
environment copies start a fresh episode and ``learner.reset`` clears their
episodic state (an extended run is a continuation, not bit-identical to a run
with the larger count from the start: finished trials were frozen meanwhile).
"""

from __future__ import annotations

import copy
import inspect
import json
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from coagents.checkpoint import CHECKPOINT_NAME, load_checkpoint, save_atomic, write_text_atomic
from coagents.episodes import EpisodeStats, finite_sum
from coagents.logger import RunLogger, add_scalar, padded
from coagents.metrics import MetricsTable, read_metrics
from coagents.node import OutputSpec
from coagents.spaces import check_action_space
from coagents.task import TaskContext, find_hook, resolve_task
from coagents.threads import TorchThreads
from coagents.vector_env import TorchVectorEnv

SUMMARY_NAME = "summary.json"
TASK_NAME = "task.json"
EVAL_DIR = "eval"
RUNNING, DONE, FAILED, STEP_CAP = "running", "done", "failed", "step_cap"
#: the evaluation env is reset with ``seed + EVAL_SEED_OFFSET`` (never a training seed)
EVAL_SEED_OFFSET = 1_000_003
#: state-dict keys of per-unit hyperparameters: constant, logged once
HYPERPARAMETERS = ("alpha", "lam", "epsilon", "temperature", "gamma")


class DivergenceError(RuntimeError):
    """A learner produced a non-finite TD error or parameter."""


@dataclass
class TrainerSettings:
    """What the loop needs to know; see the module docstring for caps and evaluation."""

    episodes: int = 100
    episode_step_cap: int | None = None
    failure_steps: int | None = 1_000_000
    trial_step_cap: int | None = None
    checkpoint_every: int = 0
    stop_after_episodes: int | None = None
    histogram_every: int = 50
    image_every: int = 100
    progress: bool = True
    primitives_node: str | None = "primitives"
    eval_every: int = 0
    eval_episodes: int = 10
    eval_step_cap: int = 10_000
    param_check_every: int = 1000

    def __post_init__(self) -> None:
        for name in ("eval_every", "param_check_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"trainer.{name} must be an integer >= 0, got {value!r}")
        for name in ("eval_episodes", "eval_step_cap"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"trainer.{name} must be an integer >= 1, got {value!r}")


class Trainer:
    """Drives a learner on a :class:`TorchVectorEnv` with one trial per env copy.

    Args:
        learner: a set-up learner (:class:`coagents.learner.Learner`) with
            ``batch_size == env.num_envs``.
        env: the trials' environments.
        run_dir: where every output goes.
        settings: episodes, caps, intervals, evaluation.
        seed: seeds the environment's first reset (and, offset, the
            evaluation env's).
        tensorboard: write TensorBoard events (``run_dir/tb``).
        flush_secs: the shortest time between TensorBoard flushes at episode ends.
        identity: the run's identity (run id, config hash), passed to
            :func:`coagents.checkpoint.save_atomic` and ``load_checkpoint`` so a
            foreign checkpoint is refused (``None``: not checked).
        task: the task hook (:mod:`coagents.task`); ``None``: the one the env
            offers, else the generic one.
        eval_env: the evaluation environment (``num_envs`` copies like
            ``env``); ``None``: a deep copy of ``env`` made now, before any step.
    """

    def __init__(
        self,
        learner,
        env: TorchVectorEnv,
        run_dir: str | Path,
        settings: TrainerSettings,
        seed: int = 0,
        tensorboard: bool = True,
        flush_secs: float = 2.0,
        identity: dict | None = None,
        task: Any = None,
        eval_env: TorchVectorEnv | None = None,
    ):
        if learner.batch_size != env.num_envs:
            raise ValueError(
                f"the learner runs {learner.batch_size} replicas but the env has "
                f"{env.num_envs} copies"
            )
        check_learner_actions(learner, env)
        self.learner, self.env, self.settings, self.seed = learner, env, settings, seed
        self.run_dir = Path(run_dir)
        self.tensorboard, self.flush_secs = tensorboard, flush_secs
        self.identity = identity
        self.trials = env.num_envs
        self.task = resolve_task(task if task is not None else find_hook(env))
        self.divergence_check = True
        self._stop_reason: str | None = None
        self._both = None  # the learner's act_learn, when run() steps through it
        self.eval_env = None
        if settings.eval_every:
            if not callable(getattr(learner, "train", None)):
                raise TypeError(
                    "trainer.eval_every needs a learner with a greedy mode (train(False) / "
                    f"eval()); {type(learner).__name__} has none"
                )
            if eval_env is None:
                eval_env = copy_for_eval(env)
            if eval_env.num_envs != env.num_envs:
                raise ValueError(
                    f"eval_env has {eval_env.num_envs} copies, the trials' env {env.num_envs}"
                )
            self.eval_env = eval_env

    # -- the one place the env, act and learn are called (the learner protocol) -----------
    def _env_step(self, env: TorchVectorEnv, action: torch.Tensor):
        """``env.step(action)``: Gymnasium's five values, tensors on the device."""
        return env.step(action)

    def _act_learn(self, obs, reward, terminated, truncated, info, live):
        """Algorithm 1, lines 10-17: ``a' ~ pi(s')``, then learn; returns ``(a', signals,
        means)``: ``means`` the learner's table of the signals' mean ``|delta|`` where its
        ``act_learn`` makes one (``signal_means=True``: a network; ``signals`` are then
        only their names, ``copy_signals=False``), else ``None``.

        Where a time limit cut an episode (``truncated``), the learner bootstraps
        from the episode's final observation (``info["final_obs"]``); on steps
        without a cut it gets ``final_obs=None`` and ``truncated=None`` (no work).
        """
        cut = truncated if "final_obs" in info and bool(truncated.any()) else None
        final = None if cut is None else info["final_obs"]
        both = self._both
        if both is not None:  # the same two calls in one (a fused network: one pass, not two)
            if self._both_means:  # (the table alone: the TD errors need no copies)
                return both(obs, reward, terminated, cut, mask=live, final_obs=final,
                            signal_means=True, copy_signals=False)  # fmt: skip
            return (*both(obs, reward, terminated, cut, mask=live, final_obs=final), None)
        next_action = self.learner.act(obs, final_obs=final)
        signals = self.learner.learn(reward, terminated, cut, mask=live)
        return next_action, signals, None

    # -- state ------------------------------------------------------------------------
    def _fresh_state(self) -> None:
        B, device = self.trials, self.env.device
        self.step = 0
        self.episodes_done = [0] * B  # finished episodes per trial (Python ints: no tensor work
        # at every episode end)
        self.status = [RUNNING] * B
        self.stats = EpisodeStats(B, device, self.task)
        self.trial_steps = torch.zeros(B, dtype=torch.long, device=device)
        self.censored = 0  # censored rows written
        self.elapsed = 0.0  # wall seconds of earlier segments of a resumed run
        self.eval_seconds = 0.0
        self.table_offset = 0
        self._last_eval = 0  # progress (slowest trial's episodes) at the last evaluation
        self._eval_round = 0
        self._eval_offset = 0
        self._eval_summary: dict[str, Any] | None = None
        # the figures of the rows the final metrics summarise, by (trial, episode)
        self._final_keys = ("steps", "return", *(m.key for m in self.task.metrics))
        self._final_rows: dict[tuple[int, int], tuple[float, ...]] | None = {}

    @property
    def episode(self) -> torch.Tensor:
        """Finished episodes per trial: int64 ``[B]`` on the CPU (a copy of ``episodes_done``)."""
        return torch.tensor(self.episodes_done, dtype=torch.long)

    def _live_mask(self) -> torch.Tensor:
        return torch.tensor([s == RUNNING for s in self.status], device=self.env.device)

    def _state_dict(self, action: torch.Tensor) -> dict[str, Any]:
        env_state = self.env.get_state()
        return {
            "learner": self.learner.state_dict(),
            "env": env_state,
            "eval_env": None,  # reset with a fixed seed at every evaluation: no state to keep
            "action": action,
            "trainer": {
                "step": self.step,
                "episode": self.episode,  # (a tensor, as checkpoints have always held it)
                "episodes_setting": self.settings.episodes,
                "status": list(self.status),
                "stats": self.stats.state_dict(),
                "trial_steps": self.trial_steps,
                "censored": self.censored,
                "elapsed": self.elapsed + time.monotonic() - self._t0,
                "eval_seconds": self.eval_seconds,
                "table_offset": self.table.offset(),
                "eval": {
                    "last": self._last_eval,
                    "round": self._eval_round,
                    "offset": self.eval_table.offset() if self.eval_table else 0,
                    "summary": self._eval_summary,
                },
                "final_rows": self._final_rows_state(),
            },
        }

    def _load(self, checkpoint: dict[str, Any]) -> torch.Tensor:
        self.learner.load_state_dict(checkpoint["learner"])
        if checkpoint["env"] is None:
            raise RuntimeError(
                "this checkpoint holds no environment state (the environment cannot save "
                "one), so the run cannot resume exactly"
            )
        self.env.set_state(checkpoint["env"])
        t = checkpoint["trainer"]
        device = self.env.device
        self.step = int(t["step"])
        self.episodes_done = [int(e) for e in t["episode"].tolist()]
        self.status = list(t["status"])
        if "stats" not in t:
            raise RuntimeError(
                "this checkpoint was written by an older trainer (before task hooks: no "
                "'stats'); resume it with the version that wrote it"
            )
        self.stats.load_state_dict(t["stats"])
        self.trial_steps = t["trial_steps"].to(device)
        self.censored = int(t.get("censored", 0))
        self.elapsed = float(t["elapsed"])
        self.eval_seconds = float(t.get("eval_seconds", 0.0))
        self.table_offset = int(t["table_offset"])
        saved_eval = t.get("eval", {})
        self._last_eval = int(saved_eval.get("last", 0))
        self._eval_round = int(saved_eval.get("round", 0))
        self._eval_offset = int(saved_eval.get("offset", 0))
        self._eval_summary = saved_eval.get("summary")
        self._load_final_rows(t.get("final_rows"))
        return checkpoint["action"].to(device)

    def _extend(self, action: torch.Tensor) -> torch.Tensor:
        """Reopen trials that were done only by an episode count smaller than the settings'."""
        target = self.settings.episodes
        counts = self.episodes_done
        reopen = [s == DONE and e < target for s, e in zip(self.status, counts, strict=True)]
        for trial, e in enumerate(counts):
            if self.status[trial] == RUNNING and e >= target:
                self.status[trial] = DONE
        if not any(reopen):
            return action
        for trial, again in enumerate(reopen):
            if again:
                self.status[trial] = RUNNING
        mask = torch.tensor(reopen, device=self.env.device)
        obs = self.env.reset(mask=mask)
        if callable(getattr(self.learner, "reset", None)):
            self.learner.reset(mask)
        self.stats.clear(mask)
        self._start_episodes(mask)
        return self.learner.act(obs)

    def save_checkpoint(self, action: torch.Tensor) -> Path:
        """Write ``checkpoint.pt`` atomically, after checking the learner is finite."""
        self.check_parameters()
        state, path = self._state_dict(action), self.run_dir / CHECKPOINT_NAME
        if self.identity is None:
            return save_atomic(state, path)
        return save_atomic(state, path, identity=self.identity)

    def _load_checkpoint(self) -> dict[str, Any]:
        if self.identity is None:
            return load_checkpoint(self.run_dir, self.env.device)
        return load_checkpoint(self.run_dir, self.env.device, identity=self.identity)

    def request_stop(self, reason: str = "requested") -> None:
        """Stop at the next step boundary: write the checkpoint and the summary
        (``"interrupted": true, "stopped_by": reason``) and return from :meth:`run`.

        Safe to call from a signal handler (it only sets a flag).
        """
        self._stop_reason = str(reason)

    # -- the loop -----------------------------------------------------------------------
    def run(
        self, resume: bool = False, config_text: str | None = None, hparams: dict | None = None
    ) -> dict[str, Any]:
        """Train until every trial has stopped; returns the summary (also in summary.json).

        ``config_text`` (the run's YAML config) is logged to TensorBoard as text;
        ``hparams`` (flat scalars or strings) go to TensorBoard's HParams tab, with
        the network's hyperparameters and the final metrics.
        """
        self._hparams = hparams
        # act then learn in one call where the learner offers it and its act and learn
        # are its class's own (not replaced on the instance, e.g. wrapped by a test)
        own = getattr(self.learner, "__dict__", {})
        both = getattr(self.learner, "act_learn", None)
        self._both = both if "act" not in own and "learn" not in own else None
        self._both_means = self._both is not None and all(
            _takes(self._both, keyword) for keyword in ("signal_means", "copy_signals")
        )
        self._fresh_state()
        self._t0 = time.monotonic()
        self.eval_table = None
        if resume:
            action = self._load(self._load_checkpoint())
            self.table = MetricsTable(self.run_dir, resume_offset=self.table_offset)
            if self._final_rows is None:  # (an older checkpoint: the rows are in the table)
                self._final_rows = {}
                self._keep_final(read_metrics(self.table.path))  # (cut back to the offset)
            action = self._extend(action)
        else:
            self.table = MetricsTable(self.run_dir)
            obs = self.env.reset(seed=self.seed)
            self._start_episodes(torch.ones(self.trials, dtype=torch.bool))
            action = self.learner.act(obs)
            write_text_atomic(
                json.dumps(self.task.describe(), indent=2) + "\n", self.run_dir / TASK_NAME
            )
        if self.eval_env is not None:
            self.eval_table = _eval_table(self.run_dir, self._eval_offset if resume else None)
        self.logger = RunLogger(
            self.run_dir,
            enabled=self.tensorboard,
            purge_step=self.step + 1 if resume else None,
            flush_secs=self.flush_secs,
        )
        self._logged_at: dict[str, int] = {}
        if not resume:
            if config_text is not None:
                self.logger.text("config", f"```yaml\n{config_text}\n```")
            self._log_hyperparameters()
        done_target = self.settings.episodes * self.trials
        bar = tqdm(
            total=done_target,
            initial=sum(self.episodes_done),
            unit="ep",
            disable=not self.settings.progress,
            dynamic_ncols=True,
            leave=True,
        )
        self._bar, self._postfix_at = bar, -float("inf")
        # the last 10 episode lengths per trial (the bar's figure)
        self._recent = deque(maxlen=10 * self.trials)
        start_step, start_time = self.step, time.monotonic()
        stop_at = self.settings.stop_after_episodes
        check_every = self.settings.param_check_every
        self._last_checkpoint = self._progress()
        live = self._live_mask()
        self._live_f = live.double()
        any_live = bool(live.any())  # changes only when an episode ends: no per-step sync
        live_for = list(self.status)  # (the statuses `live` was made from)
        try:
            while any_live:
                if self._stop_reason is not None:
                    self.save_checkpoint(action)
                    return self._finish(start_step, start_time, stopped_by=self._stop_reason)
                action, ended = self._step(action, live)
                if check_every and self.step % check_every == 0:
                    self.check_parameters()
                if ended:
                    if self.status != live_for:  # (a trial stopped: most ends stop none)
                        live = self._live_mask()
                        self._live_f = live.double()
                        any_live = bool(live.any())
                        live_for = list(self.status)
                    progress = self._progress()
                    every = self.settings.eval_every
                    if every and progress // every > self._last_eval // every and any_live:
                        self.evaluate()
                        self._last_eval = progress
                    if stop_at is not None and progress >= stop_at and any_live:
                        self.save_checkpoint(action)
                        reason = "stop_after_episodes"
                        return self._finish(start_step, start_time, stopped_by=reason)
                    every = self.settings.checkpoint_every
                    if every and progress // every > self._last_checkpoint // every:
                        self.save_checkpoint(action)
                        self._last_checkpoint = progress
        except DivergenceError as error:
            self._write_failure(error)
            raise
        finally:
            bar.close()
        if self.eval_env is not None and self._last_eval < self._progress():
            self.evaluate()
            self._last_eval = self._progress()
        try:
            self.save_checkpoint(action)
        except DivergenceError as error:
            self._write_failure(error)
            raise
        return self._finish(start_step, start_time, stopped_by=None)

    def _progress(self) -> int:
        """Episodes finished by the slowest trial (stopped trials count as complete)."""
        counts = [
            self.settings.episodes if s != RUNNING else int(e)
            for s, e in zip(self.status, self.episodes_done, strict=True)
        ]
        return min(counts)

    def _step(self, action: torch.Tensor, live: torch.Tensor):
        """One batch step: env, act, learn, bookkeeping. Returns (next action, any ended)."""
        obs, reward, terminated, truncated, info = self._env_step(self.env, action)
        self.step += 1
        self.stats.add(reward, info, live, self._live_f)
        self.trial_steps += live
        next_action, signals, means = self._act_learn(
            obs, reward, terminated, truncated, info, live
        )
        if means is not None:  # (the learner's table: [n_signals, B], two small ops)
            total = self.stats.add_signals(signals, self._live_f, means)
        else:
            with TorchThreads(1):  # (|delta| of every signal: see coagents.threads)
                total = self.stats.add_signals(signals, self._live_f)
        if self.divergence_check and signals and not finite_sum(total):
            self._raise_divergence(signals, means)
        ended = (terminated | truncated) & live
        # (an episode in progress, or a trial, cannot have taken more steps than the
        # run: below each threshold its check is skipped, with the same outcome)
        failing = None
        fail_at = self.settings.failure_steps
        if fail_at is not None and self.step >= fail_at:
            failing = (self.stats.steps >= fail_at) & live & ~ended
        capped = None
        cap = self.settings.trial_step_cap
        if cap is not None and self.step >= cap:
            capped = (self.trial_steps >= cap) & live
        if not bool(ended.any()) and not _any(failing) and not _any(capped):
            return next_action, False
        if "final_obs" not in info and bool(truncated.any()):  # (checked where episodes end:
            # the step's hot path pays nothing; learn took the cut for none, so the run stops)
            raise ValueError(
                "the env cut an episode (truncated) but its info has no 'final_obs': a "
                "learner bootstraps from the cut episode's last observation, and the "
                "observation returned already starts the next episode. Give info['final_obs'] "
                "and info['_final_obs'] as Gymnasium's SAME_STEP autoreset does "
                "(coagents.vector_env)"
            )
        self._end_episodes(ended, terminated, failing, capped)
        return next_action, True

    # -- the divergence guard -----------------------------------------------------------
    def _raise_divergence(self, signals, means: torch.Tensor | None) -> None:
        """Name the first node with a non-finite TD error: from the learner's table of
        means where it gave one (a mean of ``|delta|`` is finite exactly where every
        value is), else from the signals."""
        if means is not None:
            rows = zip(signals, ~torch.isfinite(means), strict=True)
        else:
            rows = (
                (name, ~torch.isfinite(delta.reshape(delta.shape[0], -1)).all(-1))
                for name, delta in signals.items()
            )
        for name, bad in rows:
            if bool(bad.any()):
                trials = bad.nonzero().flatten().tolist()
                raise DivergenceError(
                    f"node '{name}' produced a non-finite TD error at step {self.step} "
                    f"(trials {trials}); {self._last_good()}"
                )
        raise DivergenceError(f"non-finite TD error at step {self.step}; {self._last_good()}")

    def _last_good(self) -> str:
        path = self.run_dir / CHECKPOINT_NAME
        if path.is_file():
            return f"the last good checkpoint is {path}"
        if self.settings.checkpoint_every:
            return "no checkpoint was written yet"
        return "no checkpoint was written before (set trainer.checkpoint_every)"

    def check_parameters(self) -> None:
        """Raise :class:`DivergenceError` naming the first non-finite tensor of the learner.

        Every floating tensor of ``learner.state_dict()`` (weights, traces and
        per-unit state of every node) is checked with one host synchronisation;
        the message names the tensor and the trials affected.
        """
        tensors = [
            (name, value)
            for name, value in self.learner.state_dict().items()
            if isinstance(value, torch.Tensor) and value.is_floating_point() and value.numel()
        ]
        if not tensors:
            return
        # a tensor is finite iff its min and max are (both propagate NaN): one pass
        # each, no temporary (isfinite().all() was 15x slower), on one thread
        # (milliseconds of work: more threads only wait for busy cores)
        with TorchThreads(1):
            ends = torch.stack([torch.stack(torch.aminmax(v)).double() for _, v in tensors])
            flags = torch.isfinite(ends).all(1)
        if bool(flags.all()):
            return
        name, value = tensors[int((~flags).nonzero()[0])]
        detail = ""
        if value.dim() and value.shape[0] == self.trials:
            trials = (~torch.isfinite(value.reshape(self.trials, -1)).all(-1)).nonzero()
            detail = f" (trials {trials.flatten().tolist()})"
        raise DivergenceError(
            f"parameter '{name}' is not finite at step {self.step}{detail}; {self._last_good()}"
        )

    def _write_failure(self, error: BaseException) -> None:
        """Keep the rows written so far and say why the run stopped (never masks ``error``)."""
        try:
            self.table.flush()
            summary = self._summary(
                self.step, time.monotonic(), stopped_by="divergence", error=str(error)
            )
            write_text_atomic(json.dumps(summary, indent=2) + "\n", self.run_dir / SUMMARY_NAME)
            self.logger.close()
        except Exception:  # noqa: BLE001, S110  (the divergence is the error to report)
            pass

    # -- episode ends -------------------------------------------------------------------
    def _context(self, learner=None, env=None) -> TaskContext:
        return TaskContext(
            learner=self.learner if learner is None else learner,
            env=self.env if env is None else env,
            step=self.step,
            primitives_node=self.settings.primitives_node,
        )

    def _start_episodes(self, mask: torch.Tensor) -> None:
        if self.task.start_metrics:
            values = self.task.call("episode_start", self._context(), {})
            self.stats.set_start(values, mask)

    def _end_episodes(self, ended, terminated, failing, capped) -> None:
        wall = round(self.elapsed + time.monotonic() - self._t0, 3)
        terminated = terminated.tolist()
        finished = [i for i, e in enumerate(ended.tolist()) if e]
        # a trial stops by failing (an episode in progress too long: never one that
        # just ended) or by its step cap (also on the step its episode ended)
        stopped: dict[int, str] = {}
        if failing is not None:
            stopped.update({i: FAILED for i in failing.nonzero().flatten().tolist()})
        if capped is not None:
            for i in capped.nonzero().flatten().tolist():
                stopped.setdefault(i, STEP_CAP)
        steps = self.stats.steps.tolist()
        censored = [i for i in sorted(stopped) if i not in finished and steps[i] > 0]
        episodes = self.episodes_done
        fields = {}
        for trial in finished + censored:
            fields[trial] = {
                "trial": trial,
                "episode": episodes[trial],
                "terminated": trial in finished and bool(terminated[trial]),
                "censored": trial in censored,
                "global_step": self.step,
                "wall_time": wall,
            }
        rows = self.stats.rows(finished, fields)
        if censored:
            rows += self.stats.rows(censored, fields)
        self.censored += len(censored)
        for trial in finished:
            episodes[trial] += 1
            if episodes[trial] >= self.settings.episodes:
                self.status[trial] = DONE
        for trial, status in stopped.items():
            if self.status[trial] == RUNNING:
                self.status[trial] = status
        reset = ended
        if censored:
            reset = ended.clone()
            reset[censored] = True
        self.stats.clear(reset)
        if finished:
            self._start_episodes(ended)
        if rows:
            self.table.append(rows)
            self._keep_final(rows)
            self._log_rows(rows, finished=len(finished), total=sum(episodes))

    # -- logging ------------------------------------------------------------------------
    def _log_rows(self, rows: list[dict], finished: int, total: int | None = None) -> None:
        """Log the rows of one step's ended episodes; ``total``: episodes finished in all."""
        step = self.step
        if total is None:
            total = sum(self.episodes_done)
        scalars = []
        for row in rows:
            trial = padded(row["trial"], self.trials)
            scalars.append((f"trials/episode_steps/{trial}", row["steps"]))
            scalars.append((f"trials/episode_return/{trial}", row["return"]))
            self._recent.append(row["steps"])
        n = len(rows)
        scalars.append(("charts/episode_steps", sum(r["steps"] for r in rows) / n))
        scalars.append(("charts/episode_return", sum(r["return"] for r in rows) / n))
        scalars.append(("charts/episodes", total))
        for m in self.task.metrics:
            scalars.append((f"charts/{m.tag}", sum(r[m.key] for r in rows) / n))
        for key in rows[0]:
            if key.startswith("td_abs/"):
                scalars.append((f"losses/{key}", sum(r[key] for r in rows) / n))
        wall = time.monotonic() - self._t0
        sps = self.trials * self.step / max(wall + self.elapsed - self.eval_seconds, 1e-9)
        scalars.append(("charts/steps_per_second", sps))
        self._scalars(scalars, step)
        if not self._bar.disable and wall - self._postfix_at >= self._bar.mininterval:
            self._postfix_at = wall  # (as often as the bar is drawn, not at every episode end)
            recent = sum(self._recent) / len(self._recent)
            length = "steps_to_goal" if self.task.goal else "episode_length"
            self._bar.set_postfix(
                {length: f"{recent:.1f}", "trial_steps_s": f"{sps:.0f}"}, refresh=False
            )
        self._bar.update(finished)
        self._maybe_log_model(before=total - finished, total=total)
        self.logger.flush()

    def _scalars(self, scalars: list[tuple[str, float]], step: int) -> None:
        """Scalars of one step as one TensorBoard event (a summary of several values).

        TensorBoard shows exactly what one event per scalar shows (the same
        tags, values and steps); one event instead of a dozen per step keeps
        the dashboard cheap: each event costs a protobuf, a hand-off to the
        writer thread and the work there (its record's checksum too, unless
        :func:`coagents.logger.use_fast_checksums` is in use), and the writer
        thread shares the interpreter with the training loop. A scalar that
        cannot be logged is recorded as the logger records a failed call.
        """
        log = self.logger
        if log.writer is None:
            return
        from tensorboard.compat.proto.summary_pb2 import Summary

        summary = Summary()
        for tag, value in scalars:
            try:
                add_scalar(summary, tag, value)
            except Exception as error:  # noqa: BLE001  (logging never stops a run)
                log._failed(tag, error)
        if summary.value:
            try:
                log.writer._get_file_writer().add_summary(summary, step)
            except Exception as error:  # noqa: BLE001
                log._failed("charts", error)

    def _maybe_log_model(self, before: int, total: int | None = None) -> None:
        """Histograms and images every ``*_every`` episodes of the trials' mean progress."""
        total = sum(self.episodes_done) if total is None else total
        per_round = self.trials

        def crossed(every: int) -> bool:
            return bool(every) and total // (every * per_round) > before // (every * per_round)

        if crossed(self.settings.histogram_every):
            self.log_histograms()
        if crossed(self.settings.image_every):
            self.log_images()

    def _once_per_step(self, what: str) -> bool:
        """Whether ``what`` has not been logged at this step yet (and mark it)."""
        if self._logged_at.get(what) == self.step:
            return False
        self._logged_at[what] = self.step
        return True

    def _node_tensors(self, hyper: bool):
        """``(tag, tensor)`` of every node's weights (``hyper=False``) or hyperparameters."""
        nodes = getattr(self.learner, "nodes", {}) or {}
        for name, module in nodes.items():
            for key, value in module.state_dict().items():
                if not (isinstance(value, torch.Tensor) and value.is_floating_point()):
                    continue
                is_hyper = key.endswith(HYPERPARAMETERS)
                if (key.endswith("weight") and not hyper) or (is_hyper and hyper):
                    yield f"coagents/{name}/{key}", value

    def _log_hyperparameters(self) -> None:
        """The nodes' per-unit hyperparameters, once, at step 0 (they are constant)."""
        for tag, value in self._node_tensors(hyper=True):
            self.logger.histogram(tag, value, 0)

    def network_hparams(self) -> dict[str, float | str]:
        """The nodes' hyperparameters as HParams: the value if constant, else ``"lo..hi"``."""
        out: dict[str, float | str] = {}
        for tag, value in self._node_tensors(hyper=True):
            key = "network/" + tag.removeprefix("coagents/")
            lo, hi = float(value.min()), float(value.max())
            out[key] = lo if lo == hi else f"{lo:.4g}..{hi:.4g}"
        return out

    def log_histograms(self) -> None:
        if self.logger.writer is None or not self._once_per_step("histograms"):
            return  # nothing is drawn for a disabled logger
        for tag, value in self._node_tensors(hyper=False):
            self.logger.histogram(tag, value, self.step)
        ctx = self._context()
        for tag, value in self._task_call("histograms", ctx, {}).items():
            self.logger.histogram(tag, torch.as_tensor(value), self.step)
        for tag, value in self._task_call("scalars", ctx, {}).items():
            self.logger.scalar(tag, float(value), self.step)

    def log_images(self) -> None:
        if self.logger.writer is None or not self._once_per_step("images"):
            return
        images = dict(self._task_call("images", self._context(), {}))
        if "environment" not in images and _renders(self.env):
            images["environment"] = self.env.render(0)
        for name, image in images.items():
            self.logger.image(f"images/{name}", image, self.step)

    def _task_call(self, method: str, ctx: TaskContext, default):
        """A hook call made for logging: a failure is recorded, never raised."""
        try:
            return self.task.call(method, ctx, default)
        except Exception as error:  # noqa: BLE001  (logging never stops a run)
            self.logger._failed(f"task.{method}", error)
            return default

    # -- evaluation -----------------------------------------------------------------------
    @torch.no_grad()
    def evaluate(self) -> list[dict[str, Any]]:
        """Greedy evaluation episodes of every trial (module docstring); returns the rows."""
        t0 = time.monotonic()
        settings, env = self.settings, self.eval_env
        torch_rng, numpy_rng = torch.random.get_rng_state(), np.random.get_state()  # noqa: NPY002
        cuda = env.device.type == "cuda"
        cuda_rng = torch.cuda.get_rng_state(env.device) if cuda else None
        try:
            learner = copy.deepcopy(self.learner)
            learner.train(False)
            rows = self._eval_episodes(learner, env, settings.eval_episodes, settings.eval_step_cap)
        finally:
            torch.random.set_rng_state(torch_rng)
            np.random.set_state(numpy_rng)  # noqa: NPY002  (restore what others may use)
            if cuda:
                torch.cuda.set_rng_state(cuda_rng, env.device)
        self.eval_table.append(rows)
        self._log_eval(rows)
        self._eval_round += 1
        self.eval_seconds += time.monotonic() - t0
        return rows

    def _eval_episodes(self, learner, env, episodes: int, cap: int) -> list[dict[str, Any]]:
        B, device = self.trials, env.device
        stats = EpisodeStats(B, device, self.task)
        ctx = self._context(learner, env)
        obs = env.reset(seed=self.seed + EVAL_SEED_OFFSET)
        everyone = torch.ones(B, dtype=torch.bool, device=device)
        if self.task.start_metrics:
            stats.set_start(self.task.call("episode_start", ctx, {}), everyone)
        count = [0] * B
        live = everyone.clone()
        live_f = live.double()
        rows: list[dict[str, Any]] = []
        action = learner.act(obs)
        while True:
            obs, reward, terminated, truncated, info = self._env_step(env, action)
            stats.add(reward, info, live, live_f)
            ended = (terminated | truncated) & live
            cut = (stats.steps >= cap) & live & ~ended
            if bool(ended.any()) or bool(cut.any()):
                wall = round(self.elapsed + time.monotonic() - self._t0, 3)
                out = ended | cut
                trials = out.nonzero().flatten().tolist()
                fields = {
                    i: {
                        "round": self._eval_round,
                        "trial": i,
                        "episode": count[i],
                        "terminated": bool(terminated[i]),
                        "censored": bool(cut[i]),
                        "train_episodes": self.episodes_done[i],
                        "global_step": self.step,
                        "wall_time": wall,
                    }
                    for i in trials
                }
                rows += stats.rows(trials, fields)
                for i in trials:
                    count[i] += 1
                stats.clear(out)
                if bool(cut.any()):
                    obs = env.reset(mask=cut)
                if callable(getattr(learner, "reset", None)):
                    learner.reset(out)
                live = torch.tensor([c < episodes for c in count], device=device)
                if not bool(live.any()):
                    break
                live_f = live.double()
                if self.task.start_metrics:
                    stats.set_start(self.task.call("episode_start", ctx, {}), out)
            action = learner.act(obs)
        stats.td.clear()
        return [{k: v for k, v in r.items() if not k.startswith("td_abs/")} for r in rows]

    def _log_eval(self, rows: list[dict[str, Any]]) -> None:
        log, step, n = self.logger, self.step, len(rows)
        log.scalar("eval/episode_return", sum(r["return"] for r in rows) / n, step)
        log.scalar("eval/episode_steps", sum(r["steps"] for r in rows) / n, step)
        log.scalar("eval/censored_fraction", sum(r["censored"] for r in rows) / n, step)
        for m in self.task.metrics:
            log.scalar(f"eval/{m.tag}", sum(r[m.key] for r in rows) / n, step)
        per_trial = {}
        for r in rows:
            per_trial.setdefault(r["trial"], []).append(r["return"])
        means = [sum(v) / len(v) for v in per_trial.values()]
        mean = sum(means) / len(means)
        sem = float(np.std(means, ddof=1) / np.sqrt(len(means))) if len(means) > 1 else 0.0
        self._eval_summary = {
            "round": self._eval_round,
            "global_step": step,
            "episodes_per_trial": self.settings.eval_episodes,
            "return_mean": mean,
            "return_sem": sem,
            "steps_mean": sum(r["steps"] for r in rows) / n,
            "censored": sum(r["censored"] for r in rows),
        }
        log.flush()

    # -- the end --------------------------------------------------------------------------
    def _final_first(self) -> int:
        """The first episode of each trial's last 10% (at least its last episode)."""
        return self.settings.episodes - max(self.settings.episodes // 10, 1)

    def _keep_final(self, rows: Iterable[dict[str, Any]]) -> None:
        """Keep the figures of the rows in each trial's last 10% of episodes.

        Every such row is kept, however the trials' ends interleave (a buffer of
        the last ``trials * window`` rows lost the rows of a trial that finished
        early), and they travel in the checkpoint, so a resumed run summarises
        the same rows as an uninterrupted one.
        """
        first = self._final_first()
        for row in rows:
            if row["episode"] >= first:
                values = (row.get(k) for k in self._final_keys)
                figures = tuple(float("nan") if v is None else float(v) for v in values)
                self._final_rows[(int(row["trial"]), int(row["episode"]))] = figures

    def _final_rows_state(self) -> dict[str, Any]:
        """The kept rows for the checkpoint: tensors and strings (``weights_only``-safe)."""
        keys = sorted(self._final_rows)
        return {
            "keys": list(self._final_keys),
            "index": torch.tensor(keys, dtype=torch.long).reshape(len(keys), 2),
            "values": torch.tensor(
                [self._final_rows[k] for k in keys], dtype=torch.float64
            ).reshape(len(keys), len(self._final_keys)),
        }

    def _load_final_rows(self, saved: dict[str, Any] | None) -> None:
        """The checkpoint's kept rows; ``None`` (an older checkpoint): read from the table."""
        if saved is None:
            self._final_rows = None
            return
        if list(saved["keys"]) != list(self._final_keys):
            raise ValueError(
                f"the checkpoint's final-metric columns {list(saved['keys'])} are not the "
                f"task's {list(self._final_keys)}: it was written for another task"
            )
        index, values = saved["index"].tolist(), saved["values"].tolist()
        self._final_rows = {
            (trial, episode): tuple(v) for (trial, episode), v in zip(index, values, strict=True)
        }

    def _final_metrics(self) -> dict[str, float]:
        """Means over the rows of each trial's last 10% of episodes (and the last evaluation),
        for HParams.

        The rows are those of episodes ``episodes - max(episodes // 10, 1)`` on
        (censored ones included), every trial's, pooled; they are summed in
        (trial, episode) order, so the means do not depend on the order in
        which the trials finished, nor on a stop and resume.
        """
        first = self._final_first()
        rows = [v for k, v in sorted(self._final_rows.items()) if k[1] >= first]
        if not rows:
            return {"hparams/final_episode_steps": float("nan")}
        n = len(rows)
        column = {key: j for j, key in enumerate(self._final_keys)}

        def mean(key: str) -> float:
            return sum(r[column[key]] for r in rows) / n

        out = {
            "hparams/final_episode_steps": mean("steps"),
            "hparams/final_return": mean("return"),
        }
        for m in self.task.metrics:
            out[f"hparams/final_{m.tag}"] = mean(m.key)
        if self._eval_summary is not None:
            out["hparams/final_eval_return"] = self._eval_summary["return_mean"]
        return out

    def _summary(
        self, start_step: int, start_time: float, stopped_by: str | None, error: str | None = None
    ) -> dict[str, Any]:
        seconds = max(time.monotonic() - start_time, 1e-9)
        summary = {
            "trials": self.trials,
            "episodes": self.settings.episodes,
            "global_step": self.step,
            "status": list(self.status),
            "failed_trials": [i for i, s in enumerate(self.status) if s == FAILED],
            "step_capped_trials": [i for i, s in enumerate(self.status) if s == STEP_CAP],
            "episodes_done": list(self.episodes_done),
            "censored_episodes": self.censored,
            "interrupted": stopped_by is not None,
            "stopped_by": stopped_by,
            "wall_seconds": round(self.elapsed + time.monotonic() - self._t0, 3),
            "trial_steps_per_second": round(self.trials * (self.step - start_step) / seconds, 1),
            "task": self.task.name,
        }
        if self.eval_env is not None:
            summary["eval_seconds"] = round(self.eval_seconds, 3)
            summary["final_eval"] = self._eval_summary
        if error is not None:
            summary["error"] = error
        return summary

    def _finish(self, start_step: int, start_time: float, stopped_by: str | None) -> dict[str, Any]:
        self.table.flush()
        interrupted = stopped_by is not None
        summary = self._summary(start_step, start_time, stopped_by)
        summary.update(self._task_call("summary", self._context(), {}))
        path = self.run_dir / SUMMARY_NAME
        write_text_atomic(json.dumps(summary, indent=2) + "\n", path)  # before any final logging
        if not interrupted:
            self.log_histograms()
            self.log_images()
            params = {**(self._hparams or {}), **self.network_hparams()}
            if params:
                self.logger.hparams(params, self._final_metrics())
        self.logger.flush(force=True)
        self.logger.close()
        if self.logger.errors:
            summary["logging_errors"] = list(self.logger.errors)
            write_text_atomic(json.dumps(summary, indent=2) + "\n", path)
        self.table.close()
        if self.eval_table is not None:
            self.eval_table.close()
        return summary


def check_learner_actions(learner, env: TorchVectorEnv) -> None:
    """A learner that declares its output (a network: ``output``, an
    :class:`~coagents.node.OutputSpec`) checked against the env's action space, whether or
    not it was set up for one: a ``ValueError`` for the wrong kind or size, an
    :class:`~coagents.spaces.ActionBoundsWarning` for ``Box`` bounds it may leave (its
    actions are clipped: :mod:`coagents.spaces`). Other learners are not checked."""
    spec, space = getattr(learner, "output", None), getattr(env, "single_action_space", None)
    if not isinstance(spec, OutputSpec) or space is None:
        return
    name = getattr(learner, "output_name", None)
    who = f"network output '{name}'" if name else f"the output of {type(learner).__name__}"
    check_action_space(spec, space, who)


def copy_for_eval(env: TorchVectorEnv) -> TorchVectorEnv:
    """The evaluation env a Trainer makes when given none: a deep copy of ``env``.

    A function of its own so that a caller can make it (and meet its error)
    before writing anything: the Trainer itself is built when training starts.

    Raises:
        TypeError: ``env`` cannot be deep-copied (the message says what to do).
    """
    try:
        return copy.deepcopy(env)
    except Exception as error:  # noqa: BLE001
        raise TypeError(
            f"trainer.eval_every: the environment cannot be deep-copied ({error}); "
            "pass eval_env= to the Trainer"
        ) from None


def _eval_table(run_dir: Path, offset: int | None) -> MetricsTable:
    """``run_dir/eval/metrics.jsonl``: new, or cut back to ``offset`` bytes on resume."""
    directory = run_dir / EVAL_DIR
    exists = (directory / "metrics.jsonl").is_file()
    return MetricsTable(directory, resume_offset=offset if offset is not None and exists else None)


def _renders(env) -> bool:
    raw = getattr(env, "unwrapped", env)
    if getattr(raw, "render_mode", None) == "rgb_array":
        return True
    copies = getattr(raw, "envs", None)
    return bool(copies) and getattr(copies[0], "render_mode", None) == "rgb_array"


def _any(mask: torch.Tensor | None) -> bool:
    return mask is not None and bool(mask.any())


def _takes(method, keyword: str) -> bool:
    """Whether ``method`` takes the keyword argument ``keyword`` (by its signature)."""
    try:
        return keyword in inspect.signature(method).parameters
    except (TypeError, ValueError):  # (no signature to read: a builtin, say)
        return False
