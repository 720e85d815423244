"""The training loop: Algorithm 1 over a batch of independent trials.

``B`` trials run side by side as the batch dimension of the environment and of
every learner tensor (:class:`~coagents.vector_env.TorchVectorEnv` and the
learner protocol of :mod:`coagents.learner`). Each trial keeps its own episode
counter and its own record; a trial that has finished its episodes, failed,
or spent its step budget is frozen (``learn(mask=...)``) while the others go
on, and the run ends when every trial has stopped.

Step caps (all optional):

- ``episode_step_cap``: the environment truncates an episode at this length
  (the learner treats the cut as an episode end; the row says
  ``terminated: false``) and the trial goes on;
- ``failure_steps``: the paper's failure rule: a trial whose current episode
  reaches this length is stopped and recorded as failed (the paper stopped
  NAC trials after 1,000,000 steps without finishing an episode);
- ``trial_step_cap``: a trial that has taken this many steps in all stops
  (status ``step_cap``).

Outputs in the run directory: ``metrics.jsonl`` (one row per episode, see
:mod:`coagents.metrics`), TensorBoard events under ``tb/``,
``checkpoint.pt`` (every ``checkpoint_every`` episodes of the slowest trial and
at the end, written atomically) and ``summary.json`` at the end.

Resuming (``resume=True`` with the run directory of a checkpoint) restores the
learner, the environment, every counter and random generator, truncates the
metrics table to its length at the checkpoint and tells TensorBoard to drop
later events, so the resumed run continues exactly as an uninterrupted one.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from coagents.checkpoint import CHECKPOINT_NAME, load_checkpoint, save_atomic, write_text_atomic
from coagents.logger import RunLogger
from coagents.metrics import MetricsTable
from coagents.vector_env import TorchVectorEnv

SUMMARY_NAME = "summary.json"
RUNNING, DONE, FAILED, STEP_CAP = "running", "done", "failed", "step_cap"
#: a straight line at the room's maximum speed (3.98 per unit time, dt = 0.1)
MAX_STEP_LENGTH = 3.98 * 0.1


class DivergenceError(RuntimeError):
    """A learner produced a non-finite TD error or parameter."""


@dataclass
class TrainerSettings:
    """What the loop needs to know; see the module docstring for the caps."""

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


class Trainer:
    """Drives a learner on a :class:`TorchVectorEnv` with one trial per env copy.

    Args:
        learner: a set-up learner (:class:`coagents.learner.Learner`) with
            ``batch_size == env.num_envs``.
        env: the trials' environments.
        run_dir: where every output goes.
        settings: episodes, caps, intervals.
        seed: seeds the environment's first reset.
        tensorboard: write TensorBoard events (``run_dir/tb``).
        flush_secs: the shortest time between TensorBoard flushes at episode ends.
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
    ):
        if learner.batch_size != env.num_envs:
            raise ValueError(
                f"the learner runs {learner.batch_size} replicas but the env has "
                f"{env.num_envs} copies"
            )
        self.learner, self.env, self.settings, self.seed = learner, env, settings, seed
        self.run_dir = Path(run_dir)
        self.tensorboard, self.flush_secs = tensorboard, flush_secs
        self.trials = env.num_envs
        self.lidar = env.has("action_velocity")
        nodes = getattr(learner, "nodes", {})
        name = settings.primitives_node
        self.primitives = nodes[name] if name is not None and name in nodes else None
        self.divergence_check = True

    # -- state ------------------------------------------------------------------------
    def _fresh_state(self) -> None:
        B, device = self.trials, self.env.device
        zeros = dict(device=device, dtype=torch.float64)
        self.step = 0
        self.episode = torch.zeros(B, dtype=torch.long)  # finished episodes per trial (CPU)
        self.status = [RUNNING] * B
        self.ep_steps = torch.zeros(B, dtype=torch.long, device=device)
        self.trial_steps = torch.zeros(B, dtype=torch.long, device=device)
        self.ep_return = torch.zeros(B, **zeros)
        self.ep_speed = torch.zeros(B, **zeros)
        self.ep_td: dict[str, torch.Tensor] = {}
        self.straight = torch.zeros(B, **zeros)
        self.elapsed = 0.0  # wall seconds of earlier segments of a resumed run
        self.table_offset = 0

    def _live_mask(self) -> torch.Tensor:
        return torch.tensor([s == RUNNING for s in self.status], device=self.env.device)

    def _state_dict(self, action: torch.Tensor) -> dict[str, Any]:
        env_state = self.env.get_state()
        return {
            "learner": self.learner.state_dict(),
            "env": env_state,
            "action": action,
            "trainer": {
                "step": self.step,
                "episode": self.episode,
                "status": list(self.status),
                "ep_steps": self.ep_steps,
                "trial_steps": self.trial_steps,
                "ep_return": self.ep_return,
                "ep_speed": self.ep_speed,
                "ep_td": dict(self.ep_td),
                "straight": self.straight,
                "elapsed": self.elapsed + time.monotonic() - self._t0,
                "table_offset": self.table.offset(),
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
        self.step = int(t["step"])
        self.episode = t["episode"].cpu()
        self.status = list(t["status"])
        for name in ("ep_steps", "trial_steps", "ep_return", "ep_speed", "straight"):
            setattr(self, name, t[name].to(self.env.device))
        self.ep_td = {k: v.to(self.env.device) for k, v in t["ep_td"].items()}
        self.elapsed = float(t["elapsed"])
        self.table_offset = int(t["table_offset"])
        return checkpoint["action"].to(self.env.device)

    def save_checkpoint(self, action: torch.Tensor) -> Path:
        return save_atomic(self._state_dict(action), self.run_dir / CHECKPOINT_NAME)

    # -- the loop -----------------------------------------------------------------------
    def run(
        self, resume: bool = False, config_text: str | None = None, hparams: dict | None = None
    ) -> dict[str, Any]:
        """Train until every trial has stopped; returns the summary (also in summary.json).

        ``config_text`` (the run's YAML config) is logged to TensorBoard as text;
        ``hparams`` (flat scalars) go to TensorBoard's HParams tab with the final
        metrics.
        """
        self._hparams = hparams
        self._fresh_state()
        self._t0 = time.monotonic()
        if resume:
            action = self._load(load_checkpoint(self.run_dir, self.env.device))
            self.table = MetricsTable(self.run_dir, resume_offset=self.table_offset)
        else:
            self.table = MetricsTable(self.run_dir)
            obs = self.env.reset(seed=self.seed)
            self._start_episodes(torch.ones(self.trials, dtype=torch.bool))
            action = self.learner.act(obs)
        self.logger = RunLogger(
            self.run_dir,
            enabled=self.tensorboard,
            purge_step=self.step if resume else None,
            flush_secs=self.flush_secs,
        )
        if config_text is not None and not resume:
            self.logger.text("config", f"```yaml\n{config_text}\n```")
        done_target = self.settings.episodes * self.trials
        bar = tqdm(
            total=done_target,
            initial=int(self.episode.sum()),
            unit="ep",
            disable=not self.settings.progress,
            dynamic_ncols=True,
            leave=True,
        )
        self._bar, self._recent, self._recent_rows = bar, [], []
        start_step, start_time = self.step, time.monotonic()
        stop_at = self.settings.stop_after_episodes
        self._last_checkpoint = self._progress()
        live = self._live_mask()
        try:
            while bool(live.any()):
                action, ended = self._step(action, live)
                if ended:
                    live = self._live_mask()
                    progress = self._progress()
                    if stop_at is not None and progress >= stop_at and bool(live.any()):
                        self.save_checkpoint(action)
                        return self._finish(start_step, start_time, interrupted=True)
                    every = self.settings.checkpoint_every
                    if every and progress // every > self._last_checkpoint // every:
                        self.save_checkpoint(action)
                        self._last_checkpoint = progress
        finally:
            bar.close()
        self.save_checkpoint(action)
        return self._finish(start_step, start_time, interrupted=False)

    def _progress(self) -> int:
        """Episodes finished by the slowest trial (stopped trials count as complete)."""
        counts = [
            self.settings.episodes if s != RUNNING else int(e)
            for s, e in zip(self.status, self.episode.tolist(), strict=True)
        ]
        return min(counts)

    def _step(self, action: torch.Tensor, live: torch.Tensor):
        """One batch step: env, act, learn, bookkeeping. Returns (next action, any ended)."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.step += 1
        self.ep_steps += live
        self.trial_steps += live
        self.ep_return += reward * live
        if self.lidar:
            speed = self.env.env.action_velocity(action).norm(dim=-1)
            self.ep_speed += speed * live
        done = terminated | truncated
        # (info has final_obs only on steps where an episode ended; None: none truncated)
        cut = truncated if "final_obs" in info and bool(truncated.any()) else None
        next_action = self.learner.act(obs, final_obs=None if cut is None else info["final_obs"])
        signals = self.learner.learn(reward, terminated, cut, mask=live)
        self._accumulate(signals, live)
        ended = done & live
        failing = None
        if self.settings.failure_steps is not None:
            failing = (self.ep_steps >= self.settings.failure_steps) & live & ~ended
        capped = None
        if self.settings.trial_step_cap is not None:
            capped = (self.trial_steps >= self.settings.trial_step_cap) & live
        if not bool(ended.any()) and not _any(failing) and not _any(capped):
            return next_action, False
        self._end_episodes(ended, terminated, failing, capped)
        return next_action, True

    def _accumulate(self, signals: dict[str, torch.Tensor], live: torch.Tensor) -> None:
        total = 0.0
        for name, delta in signals.items():
            per_trial = delta.abs().reshape(delta.shape[0], -1).mean(-1).double()
            if name not in self.ep_td:
                self.ep_td[name] = torch.zeros_like(per_trial)
            self.ep_td[name] += per_trial * live
            total = total + per_trial.sum()
        if self.divergence_check and signals and not math.isfinite(float(total)):
            self._raise_divergence(signals)

    def _raise_divergence(self, signals: dict[str, torch.Tensor]) -> None:
        for name, delta in signals.items():
            bad = ~torch.isfinite(delta.reshape(delta.shape[0], -1)).all(-1)
            if bool(bad.any()):
                trials = bad.nonzero().flatten().tolist()
                raise DivergenceError(
                    f"node '{name}' produced a non-finite TD error at step {self.step} "
                    f"(trials {trials}); {self._last_good()}"
                )
        raise DivergenceError(f"non-finite TD error at step {self.step}")

    def _last_good(self) -> str:
        path = self.run_dir / CHECKPOINT_NAME
        if path.is_file():
            return f"the last good checkpoint is {path}"
        return "no checkpoint was written before (set trainer.checkpoint_every)"

    def check_parameters(self) -> None:
        """Raise :class:`DivergenceError` naming the first non-finite parameter."""
        for name, value in self.learner.state_dict().items():
            floating = isinstance(value, torch.Tensor) and value.is_floating_point()
            if floating and not bool(torch.isfinite(value).all()):
                raise DivergenceError(
                    f"parameter '{name}' is not finite at step {self.step}; {self._last_good()}"
                )

    # -- episode ends -------------------------------------------------------------------
    def _start_episodes(self, mask: torch.Tensor) -> None:
        if self.lidar:
            distance = self.env.env.positions - torch.tensor([5.0, 5.0], device=self.env.device)
            steps = torch.ceil((distance.norm(dim=-1).double() - 1.0) / MAX_STEP_LENGTH)
            self.straight = torch.where(mask.to(self.env.device), steps, self.straight)

    def _end_episodes(self, ended, terminated, failing, capped) -> None:
        wall = self.elapsed + time.monotonic() - self._t0
        ended_list = ended.tolist()
        rows = []
        steps, returns = self.ep_steps.tolist(), self.ep_return.tolist()
        speeds, straight = self.ep_speed.tolist(), self.straight.tolist()
        terminated = terminated.tolist()
        td = {name: v.tolist() for name, v in self.ep_td.items()}
        for trial in [i for i, e in enumerate(ended_list) if e]:
            n = steps[trial]
            row = {
                "trial": trial,
                "episode": int(self.episode[trial]),
                "steps": n,
                "return": returns[trial],
                "terminated": bool(terminated[trial]),
                "global_step": self.step,
                "wall_time": round(wall, 3),
            }
            if self.lidar:
                row["speed"] = speeds[trial] / max(n, 1)
                row["straight_steps"] = straight[trial]
            for name, values in td.items():
                row[f"td_abs/{name}"] = values[trial] / max(n, 1)
            rows.append(row)
            self.episode[trial] += 1
            if self.episode[trial] >= self.settings.episodes:
                self.status[trial] = DONE
        if failing is not None:
            for trial in failing.nonzero().flatten().tolist():
                self.status[trial] = FAILED
        if capped is not None:
            for trial in capped.nonzero().flatten().tolist():
                if self.status[trial] == RUNNING:
                    self.status[trial] = STEP_CAP
        reset = ended.to(self.ep_steps.device)
        keep = ~reset
        self.ep_steps *= keep
        self.ep_return *= keep
        self.ep_speed *= keep
        for value in self.ep_td.values():
            value *= keep
        if rows:
            self._start_episodes(reset)
            self.table.append(rows)
            self._log_rows(rows)

    # -- logging ------------------------------------------------------------------------
    def _log_rows(self, rows: list[dict]) -> None:
        log, step = self.logger, self.step
        self._recent_rows.extend(rows)
        self._recent_rows = self._recent_rows[-self.trials * max(self.settings.episodes // 10, 1) :]
        for row in rows:
            trial = f"{row['trial']:02d}"
            log.scalar(f"trials/episode_steps/{trial}", row["steps"], step)
            log.scalar(f"trials/episode_return/{trial}", row["return"], step)
            self._recent.append(row["steps"])
        self._recent = self._recent[-10 * self.trials :]
        mean_steps = sum(r["steps"] for r in rows) / len(rows)
        log.scalar("charts/episode_steps", mean_steps, step)
        log.scalar("charts/episode_return", sum(r["return"] for r in rows) / len(rows), step)
        log.scalar("charts/episodes", int(self.episode.sum()), step)
        if self.lidar:
            log.scalar("charts/movement_speed", sum(r["speed"] for r in rows) / len(rows), step)
            log.scalar(
                "charts/straight_line_steps",
                sum(r["straight_steps"] for r in rows) / len(rows),
                step,
            )
        for key in rows[0]:
            if key.startswith("td_abs/"):
                log.scalar(f"losses/{key}", sum(r[key] for r in rows) / len(rows), step)
        wall = time.monotonic() - self._t0
        sps = self.step / max(wall + self.elapsed, 1e-9)
        log.scalar("charts/steps_per_second", self.trials * sps, step)
        self._bar.update(len(rows))
        recent = sum(self._recent) / len(self._recent)
        self._bar.set_postfix(
            steps_to_goal=f"{recent:.1f}", trial_steps_s=f"{self.trials * sps:.0f}", refresh=False
        )
        self._maybe_log_model(before=int(self.episode.sum()) - len(rows))
        log.flush()

    def _maybe_log_model(self, before: int) -> None:
        """Histograms and images every ``*_every`` episodes of the trials' mean progress."""
        total, per_round = int(self.episode.sum()), self.trials

        def crossed(every: int) -> bool:
            return bool(every) and total // (every * per_round) > before // (every * per_round)

        if crossed(self.settings.histogram_every):
            self.log_histograms()
        if crossed(self.settings.image_every):
            self.log_images()

    def log_histograms(self) -> None:
        nodes = getattr(self.learner, "nodes", {})
        for name, module in nodes.items():
            for key, value in module.state_dict().items():
                logged = key.endswith(("weight", "alpha", "lam", "epsilon", "temperature", "gamma"))
                if logged and isinstance(value, torch.Tensor) and value.is_floating_point():
                    self.logger.histogram(f"coagents/{name}/{key}", value, self.step)
        if self.primitives is not None and self.lidar:
            speeds = self.primitive_speeds()
            self.logger.histogram("coagents/primitives/speed", speeds, self.step)
            for index, value in enumerate(speeds.mean(0).tolist()):
                self.logger.scalar(f"coagents/primitives/speed_{index + 1}", value, self.step)

    def primitive_speeds(self, samples: int = 256) -> torch.Tensor:
        """Expected speed of every motor primitive ``[B, P]`` (Monte Carlo over its draws)."""
        probs = self.primitives.probabilities()  # [B, P, 50]
        g = torch.Generator(device=probs.device).manual_seed(12345)
        draws = torch.rand((samples, *probs.shape), generator=g, device=probs.device) < probs
        return self.env.env.action_velocity(draws).norm(dim=-1).mean(0)

    def log_images(self) -> None:
        from coagents.figures import figure_to_array, primitive_figure

        if self.primitives is not None and self.lidar:
            probs = self.primitives.probabilities()[0].cpu().numpy()
            speeds = self.primitive_speeds()[0].cpu().numpy()
            modified = bool(self.env.env.config.modified)
            fig = primitive_figure(
                probs, modified=modified, speeds=speeds, title=f"trial 0, step {self.step}"
            )
            self.logger.image("images/motor_primitives", figure_to_array(fig), self.step)
        if getattr(self.env.env, "render_mode", None) == "rgb_array":
            self.logger.image("images/environment", self.env.render(0), self.step)

    # -- the end --------------------------------------------------------------------------
    def _final_metrics(self) -> dict[str, float]:
        """Mean steps (and speed) over each trial's last 10% of episodes, for HParams."""
        window = max(self.settings.episodes // 10, 1)
        rows = [r for r in self._recent_rows if r["episode"] >= self.settings.episodes - window]
        if not rows:
            return {"hparams/final_episode_steps": float("nan")}
        out = {"hparams/final_episode_steps": sum(r["steps"] for r in rows) / len(rows)}
        if self.lidar:
            out["hparams/final_movement_speed"] = sum(r["speed"] for r in rows) / len(rows)
        return out

    def _finish(self, start_step: int, start_time: float, interrupted: bool) -> dict[str, Any]:
        self.table.flush()
        seconds = time.monotonic() - start_time
        summary = {
            "trials": self.trials,
            "episodes": self.settings.episodes,
            "global_step": self.step,
            "status": list(self.status),
            "failed_trials": [i for i, s in enumerate(self.status) if s == FAILED],
            "step_capped_trials": [i for i, s in enumerate(self.status) if s == STEP_CAP],
            "episodes_done": self.episode.tolist(),
            "interrupted": interrupted,
            "wall_seconds": round(self.elapsed + time.monotonic() - self._t0, 3),
            "trial_steps_per_second": round(
                self.trials * (self.step - start_step) / max(seconds, 1e-9), 1
            ),
        }
        if self.primitives is not None and self.lidar:
            summary["primitive_speeds"] = self.primitive_speeds().tolist()
        if not interrupted:
            self.check_parameters()
            self.log_histograms()
            self.log_images()
            if self._hparams:
                self.logger.hparams(self._hparams, self._final_metrics())
        write_text_atomic(json.dumps(summary, indent=2) + "\n", self.run_dir / SUMMARY_NAME)
        self.logger.flush(force=True)
        self.table.close()
        return summary


def _any(mask: torch.Tensor | None) -> bool:
    return mask is not None and bool(mask.any())
