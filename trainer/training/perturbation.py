"""Random perturbation, the paper's baseline B3 (Saphal et al. 2021, Sec. 5, RQ4), and an ablation.

``random-perturbation`` (B3): the base learner at a *constant* rate (alpha_0), its parameters
randomly perturbed at regular intervals and saved at each interval's end. Interval ``i = 1..M``
spans the same env steps as SEERL's cycle ``i`` (``c = ceil(T/M)``); at the start of every interval
but the first, :func:`perturb_parameters` adds Gaussian noise to every parameter tensor the
learner's optimizers train, scaled to that tensor: ``theta <- theta + scale * std(theta) * N(0, I)``
(``scale`` = ``TrainConfig.perturb_scale``). Target networks and ACER's averaged network are
copies, not trained parameters: they are left alone and follow the perturbed network by their
usual updates. A tensor whose values are all equal (a 1-element tensor such as SAC's log entropy
coefficient or a scalar ``log_std``, an all-zero bias) has ``std = 0`` and is not moved. The
noise of interval ``i`` comes from its own generator (:func:`trainer.seeds.perturbation_seed`), so
a resumed run perturbs exactly as the uninterrupted one would have.

``cyclic-gradient-noise`` (ablation, the earlier reading of B3): SEERL's cyclic rate unchanged,
but at each cycle start the gradients of the first ``perturb_updates`` optimizer steps are replaced
by random directions of the same norm (:class:`GradientPerturbation`), an optimizer step pre-hook
on every optimizer of the learner, so it applies to whatever SB3 computes (actor, critic, entropy
coefficient) without touching its ``train()``. (TRPO's policy step is its trust-region line search,
not an optimizer step; there only the value function's updates are perturbed.)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch


def learner_optimizers(model) -> list[torch.optim.Optimizer]:
    """Every optimizer of an SB3 learner: policy/actor/critic optimizers and SAC's ent_coef one."""
    found: list[torch.optim.Optimizer] = []
    for module in model.policy.modules():
        opt = getattr(module, "optimizer", None)
        if isinstance(opt, torch.optim.Optimizer) and all(opt is not o for o in found):
            found.append(opt)
    ent = getattr(model, "ent_coef_optimizer", None)
    if isinstance(ent, torch.optim.Optimizer):
        found.append(ent)
    return found


def learner_parameters(model) -> list[torch.Tensor]:
    """The tensors the learner's optimizers train, each once, in a fixed order (online networks;
    not target or averaged copies)."""
    found: list[torch.Tensor] = []
    seen: set[int] = set()
    for opt in learner_optimizers(model):
        for group in opt.param_groups:
            for param in group["params"]:
                if id(param) not in seen:
                    seen.add(id(param))
                    found.append(param)
    return found


def check_perturbation_settings(*, scale: float, updates: int) -> None:
    """Refuse a non-positive noise scale or gradient-noise count (before anything is trained)."""
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not math.isfinite(scale):
        raise ValueError(f"perturb_scale must be a finite number > 0, got {scale!r}")
    if scale <= 0:
        raise ValueError(f"perturb_scale must be > 0 (noise std / tensor std), got {scale!r}")
    if isinstance(updates, bool) or not isinstance(updates, int) or updates < 1:
        raise ValueError(f"perturb_updates must be an integer >= 1, got {updates!r}")


def parameter_noise(
    param: torch.Tensor, *, scale: float, generator: torch.Generator
) -> torch.Tensor:
    """B3's noise for one tensor: ``scale * std(param) * N(0, I)``, same shape (zero if std = 0)."""
    std = param.detach().std(correction=0) if param.numel() > 1 else param.new_zeros(())
    noise = torch.randn(param.shape, generator=generator, dtype=param.dtype, device="cpu")
    return noise.to(param.device) * (scale * std)


@dataclass(frozen=True)
class Perturbation:
    """What one B3 perturbation did; kept in the record of the snapshot that ends its interval."""

    interval: int  # the interval (1..M) whose start it marks
    step: int  # env step at which it was applied
    scale: float  # noise std as a fraction of each tensor's std
    seed: int  # seed of the noise generator (trainer.seeds.perturbation_seed)
    norm: float  # ||delta||_2 over all perturbed tensors
    relative: float  # ||delta|| / ||theta|| (theta before the perturbation)
    tensors: int  # tensors moved (std > 0)

    def to_json(self) -> dict:
        return asdict(self)


def perturb_parameters(
    params: list[torch.Tensor], *, scale: float, seed: int
) -> tuple[float, float, int]:
    """Add :func:`parameter_noise` to each tensor in place; ``(||delta||, ||theta||, moved)``.

    The noise is drawn tensor by tensor, in ``params`` order, from a generator seeded ``seed``.
    """
    generator = torch.Generator().manual_seed(int(seed))
    delta_sq = theta_sq = 0.0
    moved = 0
    with torch.no_grad():
        for param in params:
            delta = parameter_noise(param, scale=scale, generator=generator)
            theta_sq += float(param.double().pow(2).sum())
            delta_sq += float(delta.double().pow(2).sum())
            moved += bool(delta.abs().max() > 0) if delta.numel() else 0
            param.add_(delta)
    return math.sqrt(delta_sq), math.sqrt(theta_sq), moved


def perturb_learner(model, *, interval: int, step: int, scale: float, seed: int) -> Perturbation:
    """B3 at the start of ``interval``: perturb every trained parameter of ``model`` in place."""
    norm, theta, moved = perturb_parameters(learner_parameters(model), scale=scale, seed=seed)
    return Perturbation(
        interval=int(interval),
        step=int(step),
        scale=float(scale),
        seed=int(seed),
        norm=norm,
        relative=norm / theta if theta > 0 else 0.0,
        tensors=moved,
    )


class GradientPerturbation:
    """Ablation ``cyclic-gradient-noise``: replace the gradients of the next ``updates`` steps of
    each optimizer after :meth:`arm` by Gaussian directions of the same per-tensor norm."""

    def __init__(self, model, updates: int) -> None:
        self.updates = int(updates)  # optimizer steps per cycle start whose gradients are random
        self.remaining: dict[int, int] = {}
        self.handles = []
        self.perturbed = 0  # total steps perturbed so far (for tests and logs)
        self._reported = 0
        for opt in learner_optimizers(model):
            self.remaining[id(opt)] = 0
            self.handles.append(opt.register_step_pre_hook(self._hook))

    def arm(self) -> None:
        for key in self.remaining:
            self.remaining[key] = self.updates

    def _hook(self, optimizer: torch.optim.Optimizer, args, kwargs) -> None:
        key = id(optimizer)
        if self.remaining.get(key, 0) <= 0:
            return None
        self.remaining[key] -= 1
        self.perturbed += 1
        with torch.no_grad():
            for group in optimizer.param_groups:
                for param in group["params"]:
                    if param.grad is None:
                        continue
                    noise = torch.randn_like(param.grad)
                    noise *= param.grad.norm() / noise.norm().clamp_min(1e-12)
                    param.grad.copy_(noise)
        return None

    def take_perturbed(self) -> int:
        """Optimizer steps perturbed since the previous call (a cycle's count, at its end)."""
        count, self._reported = self.perturbed - self._reported, self.perturbed
        return count

    def remove(self) -> None:
        for handle in self.handles:
            handle.remove()
