"""The SEERL callback: drives Eq. 1 from the env-step counter, closes cycles with snapshots, logs.

Order of events in an SB3 ``learn()`` loop: ``on_rollout_start`` -> env steps (``on_step`` after
each, ``num_timesteps`` already advanced) -> ``on_rollout_end`` -> ``train()`` (reads the rate
from the schedule) -> next ``on_rollout_start``. So:

- ``on_rollout_end`` moves the schedule's counter to ``num_timesteps``; the ``train()`` that
  follows uses Eq. 1 at that step (TRPO's ``target_kl`` is cycled here with the same cosine
  shape). Nothing reads the rate between updates, so ``on_step`` (every env step) does not.
- Cycle i closes at the first update boundary at or after ``t = i * c`` (``on_rollout_start``,
  after the update, or at the end of training). When the rollout length divides the cycle that is
  exactly ``i * c``; otherwise the update whose rollout straddles the cycle end is run at the
  cycle's minimum rate (the schedule is clamped to the open cycle's end) and the snapshot records
  the actual step.
- ``progress.csv`` gets a row at the first update after every ``c / (2 logs_per_cycle)`` env steps (SB3's own
  ``dump_logs``, so its standard columns, plus ``train/cycle``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from trainer.schedule import CyclicSchedule, cyclic_cosine_lr
from trainer.training.perturbation import GradientPerturbation


def recent_return(model) -> float | None:
    """Mean return of the last (up to 100) finished training episodes, None before the first."""
    buffer = getattr(model, "ep_info_buffer", None)
    if not buffer:
        return None
    return float(np.mean([info["r"] for info in buffer]))


class SeerlCallback(BaseCallback):
    """Cyclic rate, snapshots at cycle ends, logging and the progress bar for one learn() call.

    ``cycle_ends``: env step at which each cycle i = 1..M ends (``i * c``; the last one is T).
    ``next_cycle``: the first cycle still open. ``on_cycle_end(cycle, step)`` writes the snapshot.
    """

    def __init__(
        self,
        *,
        cycle_ends: list[int],
        next_cycle: int,
        on_cycle_end: Callable[[int, int], None],
        schedule: CyclicSchedule | None,
        logs_per_cycle: int,
        target_kl: float | None = None,
        perturbation: GradientPerturbation | None = None,
        progress_bar: bool = False,
        total: int | None = None,
    ) -> None:
        super().__init__()
        self.cycle_ends = cycle_ends
        self.next_cycle = next_cycle
        self.on_cycle_end = on_cycle_end
        self.schedule = schedule
        self.target_kl = target_kl
        self.perturbation = perturbation
        c = cycle_ends[0]
        # Rows on a grid twice as fine as asked, so rollouts that do not divide it still give at
        # least ``logs_per_cycle`` rows per cycle (a cycle with fewer updates logs every update).
        self.log_every = max(1, c // (2 * max(1, logs_per_cycle)))
        self.next_log = 0
        self.iteration = 0
        self.show_bar = progress_bar
        self.total = total or cycle_ends[-1]
        self.bar = None
        self._bar_t = 0
        self._bar_time = 0.0

    # --- the schedule ------------------------------------------------------------------------
    def _cap(self) -> int | None:
        if self.next_cycle > len(self.cycle_ends):
            return None
        return self.cycle_ends[self.next_cycle - 1]

    def _advance(self) -> None:
        t = self.model.num_timesteps
        if self.schedule is not None:
            self.schedule.t = t
            self.schedule.cap = self._cap()
            if self.target_kl is not None:
                # TRPO: the trust region follows the same cosine shape as the rate (docs/architecture.md).
                s = self.schedule
                self.model.target_kl = self.target_kl * (
                    cyclic_cosine_lr(s.step(), alpha0=1.0, total=s.total, cycles=s.cycles)
                )

    def _on_training_start(self) -> None:
        self._next_grid_point()
        self._advance()
        if self.perturbation is not None:  # a learn() call always starts at a cycle start
            self.perturbation.arm()
        if self.show_bar:
            from tqdm.auto import tqdm

            self.bar = tqdm(
                total=self.total,
                initial=self.model.num_timesteps,
                unit="step",
                dynamic_ncols=True,
                mininterval=0.5,
                disable=None,  # no bar in a log file (stderr not a terminal), as select's
            )
            self._bar_t = self.model.num_timesteps

    def _on_step(self) -> bool:
        if self.bar is not None:
            now = time.monotonic()
            if now - self._bar_time > 0.5:
                self._refresh_bar()
                self._bar_time = now
        return True

    def _refresh_bar(self) -> None:
        assert self.bar is not None  # called only while the bar is shown
        t = self.model.num_timesteps
        self.bar.update(t - self._bar_t)
        self._bar_t = t
        ret = recent_return(self.model)
        lr = self.schedule(1.0) if self.schedule is not None else math.nan
        self.bar.set_postfix(
            cycle=f"{min(self.next_cycle, len(self.cycle_ends))}/{len(self.cycle_ends)}",
            lr=f"{lr:.2e}",
            ret="-" if ret is None else f"{ret:.1f}",
            refresh=False,
        )

    # --- cycles and logs ---------------------------------------------------------------------
    def _close_cycles(self, *, final: bool) -> None:
        t = self.model.num_timesteps
        while self.next_cycle <= len(self.cycle_ends) and (
            t >= self.cycle_ends[self.next_cycle - 1] or final
        ):
            cycle = self.next_cycle
            self.next_cycle += 1
            self._dump(cycle)
            self.on_cycle_end(cycle, t)
            if self.perturbation is not None and self.next_cycle <= len(self.cycle_ends):
                self.perturbation.arm()
        self._advance()

    def _dump(self, cycle: int) -> None:
        self.logger.record("train/cycle", cycle)
        if self.schedule is not None:
            self.logger.record("train/learning_rate", self.schedule(1.0))
        if hasattr(self.model, "rollout_buffer"):
            self.model.dump_logs(self.iteration)
        else:
            self.model.dump_logs()
        self._next_grid_point()

    def _next_grid_point(self) -> None:
        self.next_log = (self.model.num_timesteps // self.log_every + 1) * self.log_every

    def _on_rollout_start(self) -> None:
        self.iteration += 1
        self._close_cycles(final=False)
        if self.model.num_timesteps >= self.next_log:
            self._dump(min(self.next_cycle, len(self.cycle_ends)))

    def _on_rollout_end(self) -> None:
        self._advance()  # the update that follows reads the rate at this step

    def _on_training_end(self) -> None:
        self._close_cycles(final=True)
        if self.bar is not None:
            self._refresh_bar()
            self.bar.close()
