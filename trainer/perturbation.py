"""Baseline B3, "random perturbation" (Saphal et al. 2021, RQ4): same cyclic schedule, but at each
cycle start the gradients of the first updates are replaced by random values of the same norm.

Implemented as an optimizer step pre-hook on every optimizer of the learner, so it applies to
whatever SB3 computes (actor, critic, entropy coefficient) without touching its ``train()``.
Each parameter tensor's gradient is replaced by a Gaussian direction rescaled to that tensor's
gradient norm. (TRPO's policy step is its trust-region line search, not an optimizer step; there
only the value function's updates are perturbed.)
"""

from __future__ import annotations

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


class GradientPerturbation:
    """Replace the gradients of the next ``updates`` steps of each optimizer after :meth:`arm`."""

    def __init__(self, model, updates: int) -> None:
        self.updates = int(updates)  # optimizer steps per cycle start whose gradients are random
        self.remaining: dict[int, int] = {}
        self.handles = []
        self.perturbed = 0  # total steps perturbed so far (for tests and logs)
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

    def remove(self) -> None:
        for handle in self.handles:
            handle.remove()
