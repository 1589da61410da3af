"""The cyclic cosine learning rate of Eq. 1 (cosine annealing with warm restarts, SGDR).

``alpha(t) = alpha0 / 2 * (cos(pi * ((t - 1) mod c) / c) + 1)`` with ``c = ceil(T / M)`` for env
steps ``t = 1..T``. The math is the pure function :func:`cyclic_cosine_lr`, which lives in the core
(``seerl.lr_schedule``) so the server's page draws the same curve; :class:`CyclicSchedule` is the
picklable callable SB3 receives as ``learning_rate``: SB3 calls it with its ``progress_remaining``
before every ``train()`` and writes the value into every param group of every optimizer (actor,
critic, SAC's entropy coefficient), so all of them follow Eq. 1. The env-step counter comes from
the SEERL callback (``schedule.t = model.num_timesteps``), not from ``progress_remaining``, so
resuming a run never shifts the phase.

Runs of the base learner alone (plain, B1) use its usual schedule instead: :class:`ConstantRate`
or RL Zoo's linear decay :class:`LinearRate` (``lin_<alpha>`` in its hyperparameter files, whose
initial value is SEERL's alpha_0).
"""

from __future__ import annotations

from seerl.lr_schedule import cycle_length, cyclic_cosine_lr

__all__ = ["ConstantRate", "CyclicSchedule", "cycle_length", "cyclic_cosine_lr"]


class CyclicSchedule:
    """Eq. 1 as an SB3 schedule (picklable; no reference to the model).

    ``t`` is the env step of the coming update, set by the callback. ``cap`` clamps it to the end
    of the cycle that is still open: an update whose rollout straddles a cycle end is run at the
    cycle's minimum rate and closes the cycle (see ``trainer.training.callbacks``).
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
    """A constant rate: the base learner's usual one (plain and B1 runs) unless RL Zoo decays it."""

    def __init__(self, value: float) -> None:
        self.value = float(value)

    def __call__(self, progress_remaining: float) -> float:
        return self.value

    def __repr__(self) -> str:
        return f"ConstantRate({self.value})"


class LinearRate:
    """RL Zoo's ``lin_<value>``: ``value * progress_remaining``, from ``value`` down to 0 at the end
    of the ``learn()`` call (SB3's ``progress_remaining`` runs 1 -> 0); picklable."""

    def __init__(self, value: float) -> None:
        self.value = float(value)

    def __call__(self, progress_remaining: float) -> float:
        return self.value * float(progress_remaining)

    def __repr__(self) -> str:
        return f"LinearRate({self.value})"


SCHEDULES: dict[str, type[ConstantRate | LinearRate]] = {
    "constant": ConstantRate,
    "linear": LinearRate,
}
LINEAR_PREFIX = "lin_"


def parse_schedule(value: float | int | str, *, what: str) -> tuple[str, float]:
    """A rate as RL Zoo writes it -> (schedule name, initial value): ``"lin_1e-3"`` ->
    ``("linear", 0.001)``, ``3e-4`` -> ``("constant", 0.0003)``."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return "constant", float(value)
    if isinstance(value, str) and value.startswith(LINEAR_PREFIX):
        try:
            return "linear", float(value[len(LINEAR_PREFIX) :])
        except ValueError:
            pass
    raise ValueError(
        f"{what}: expected a number or {LINEAR_PREFIX}<number> (a linear schedule), got {value!r}"
    )


def usual_rate(value: float, schedule: str) -> ConstantRate | LinearRate:
    """The base learner's own schedule (plain and B1 runs), as an SB3 schedule."""
    if schedule not in SCHEDULES:
        raise ValueError(f"unknown schedule {schedule!r}; choose from {sorted(SCHEDULES)}")
    return SCHEDULES[schedule](value)


def scheduled_setting(value: float | int | str, *, what: str, usual: bool) -> float | LinearRate:
    """A schedule-able SB3 setting other than the rate (PPO's ``clip_range``): its schedule in
    plain/B1 runs (``usual``), else held at its initial value (SEERL cycles only the rate)."""
    schedule, initial = parse_schedule(value, what=what)
    return LinearRate(initial) if usual and schedule == "linear" else initial
