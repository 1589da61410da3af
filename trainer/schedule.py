"""The cyclic cosine learning rate of Eq. 1 (cosine annealing with warm restarts, SGDR).

``alpha(t) = alpha0 / 2 * (cos(pi * ((t - 1) mod c) / c) + 1)`` with ``c = ceil(T / M)`` for env
steps ``t = 1..T``. The math is the pure function :func:`cyclic_cosine_lr`, which lives in the core
(``seerl.lr_schedule``) so the server's page draws the same curve; :class:`CyclicSchedule` is the
picklable callable SB3 receives as ``learning_rate``: SB3 calls it with its ``progress_remaining``
before every ``train()`` and writes the value into every param group of every optimizer (actor,
critic, SAC's entropy coefficient), so all of them follow Eq. 1. The env-step counter comes from
the SEERL callback (``schedule.t = model.num_timesteps``), not from ``progress_remaining``, so
resuming a run never shifts the phase.
"""

from __future__ import annotations

from seerl.lr_schedule import cycle_length, cyclic_cosine_lr

__all__ = ["ConstantRate", "CyclicSchedule", "cycle_length", "cycle_of", "cyclic_cosine_lr"]


def cycle_of(t: int, *, total: int, cycles: int) -> int:
    """The cycle (1..M) env step ``t`` belongs to; steps past ``T`` stay in cycle M."""
    c = cycle_length(total, cycles)
    return min((max(int(t), 1) - 1) // c + 1, int(cycles))


class CyclicSchedule:
    """Eq. 1 as an SB3 schedule (picklable; no reference to the model).

    ``t`` is the env step of the coming update, set by the callback. ``cap`` clamps it to the end
    of the cycle that is still open: an update whose rollout straddles a cycle end is run at the
    cycle's minimum rate and closes the cycle (see ``trainer.callbacks``).
    """

    def __init__(self, alpha0: float, total: int, cycles: int) -> None:
        self.alpha0 = float(alpha0)  # alpha_0, the rate at each cycle start
        self.total = int(total)  # T, env steps of the whole run
        self.cycles = int(cycles)  # M, number of cycles
        self.t = 0  # env-step counter, updated by the callback
        self.cap: int | None = None  # end of the open cycle (env steps), or None

    def step(self) -> int:
        """The env step the rate is evaluated at: ``t`` clamped to the open cycle's end."""
        return self.t if self.cap is None else min(self.t, self.cap)

    def __call__(self, progress_remaining: float) -> float:
        return cyclic_cosine_lr(
            self.step(), alpha0=self.alpha0, total=self.total, cycles=self.cycles
        )

    def __repr__(self) -> str:
        return f"CyclicSchedule(alpha0={self.alpha0}, total={self.total}, cycles={self.cycles})"


class ConstantRate:
    """The base learner's usual constant rate (baseline B1), picklable."""

    def __init__(self, value: float) -> None:
        self.value = float(value)

    def __call__(self, progress_remaining: float) -> float:
        return self.value
