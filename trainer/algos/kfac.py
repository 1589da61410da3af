"""K-FAC natural-gradient optimiser for ``nn.Linear`` layers (Martens & Grosse 2015), with the
trust-region step size of ACKTR (Wu et al. 2017, Sec. 3.1-3.2).

For a linear layer s = W a (bias folded in as a trailing 1 on a), the Fisher block is
approximated as A (x) G with A = E[a a^T] and G = E[g g^T], g = dlog p / ds the per-sample
gradient of the model's log-likelihood with respect to the pre-activation. The natural gradient of
the layer is then G^-1 dW A^-1, computed through eigendecompositions with damping (as in
Wu et al. 2017 / OpenAI Baselines / ikostrikov's pytorch-a2c-ppo-acktr).

Usage per update (``acktr.ACKTR.train`` does this):
1. forward; ``with kfac.record_stats(): fisher_loss.backward(retain_graph=True)`` where
   fisher_loss is the *mean* negative log-likelihood of samples from the model's own
   distribution: the hooks turn its per-layer inputs/output-gradients into A and G (running
   averages, decay ``stat_decay``);
2. ``zero_grad()``; the real loss ``.backward()``; ``step()``.

``step()`` preconditions every K-FAC'd weight, scales all updates by
nu = min(1, sqrt(2 delta / (lr^2 sum_l v_l . g_l))) so that the quadratic KL of the step is at
most ``kl_clip`` (Wu et al. 2017, Sec. 3.1: eta = min(eta_max, sqrt(2 delta / dtheta^T F dtheta))),
then takes an SGD-with-momentum step of size ``lr``. ``lr`` is the param group's, so SB3's
``_update_learning_rate`` (hence Eq. 1) drives it; with ``scale_trust_region`` the KL bound is
scaled by (lr / lr_ref)^2 too, so that the cyclic rate scales the whole step even when the trust
region binds (without it, a binding trust region makes the step independent of lr). Parameters of
other modules (e.g. a Gaussian log_std) get the plain gradient.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch import Tensor, nn


def _with_bias_column(a: Tensor, layer: nn.Linear) -> Tensor:
    if layer.bias is None:
        return a
    return torch.cat([a, a.new_ones(a.shape[0], 1)], dim=1)


def input_covariance(a: Tensor, layer: nn.Linear) -> Tensor:
    """A = (1/N) sum_n a_n a_n^T with the homogeneous coordinate: (in + 1, in + 1)."""
    a = _with_bias_column(a.reshape(-1, a.shape[-1]), layer)
    return a.T @ a / a.shape[0]


def output_grad_covariance(grad_output: Tensor) -> Tensor:
    """G = (1/N) sum_n g_n g_n^T of per-sample gradients g_n = N dL/ds_n (L is a batch mean)."""
    g = grad_output.reshape(-1, grad_output.shape[-1])
    n = g.shape[0]
    g = g * n
    return g.T @ g / n


def _eigh(factor: Tensor) -> tuple[Tensor, Tensor]:
    """Eigen-decomposition of a symmetric PSD factor.

    A factor estimated from fewer samples than its size (a conv stack's 3137-wide linear layer
    early in training) is rank-deficient with many repeated zero eigenvalues, where float32
    LAPACK can fail to converge; then float64 (with a relative jitter on the diagonal if even
    that fails) takes over.
    """
    try:
        return torch.linalg.eigh(factor)
    except torch.linalg.LinAlgError:
        pass
    a = factor.double()
    try:
        d, q = torch.linalg.eigh(a)
    except torch.linalg.LinAlgError:
        jitter = 1e-10 * max(float(a.diagonal().abs().max()), 1e-30)
        d, q = torch.linalg.eigh(a + jitter * torch.eye(a.shape[0], dtype=a.dtype))
    return d.to(factor.dtype), q.to(factor.dtype)


class KFACOptimizer(torch.optim.Optimizer):
    """K-FAC with ACKTR's trust region over the ``nn.Linear`` layers of ``model``.

    Args: ``lr`` eta_max; ``momentum``; ``stat_decay`` of the running factors; ``damping`` added
    to the Kronecker eigenvalue products; ``kl_clip`` the trust region (2 delta); ``inverse_every``
    steps between eigendecompositions (T_f); ``scale_trust_region`` see the module docstring.
    """

    def __init__(
        self,
        model: nn.Module,
        lr: float = 0.25,
        momentum: float = 0.9,
        stat_decay: float = 0.99,
        damping: float = 1e-2,
        kl_clip: float = 1e-3,
        inverse_every: int = 10,
        scale_trust_region: bool = True,
    ) -> None:
        self.layers = [m for m in model.modules() if isinstance(m, nn.Linear)]
        params = [p for p in model.parameters() if p.requires_grad]
        defaults = dict(
            lr=lr,
            lr_ref=lr,
            momentum=momentum,
            stat_decay=stat_decay,
            damping=damping,
            kl_clip=kl_clip,
            inverse_every=inverse_every,
            scale_trust_region=scale_trust_region,
        )
        super().__init__(params, defaults)
        self._recording = False
        for layer in self.layers:
            layer.register_forward_hook(self._on_forward)
        self.state["kfac"] = {"steps": 0}

    # --- factor statistics ------------------------------------------------------------------
    def _on_forward(self, layer: nn.Linear, inputs: tuple[Tensor, ...], output: Tensor) -> None:
        """Keep the layer input and hook the output's gradient (fires on every backward pass;
        only passes inside :meth:`record_stats` update the factors)."""
        if not (torch.is_grad_enabled() and output.requires_grad):
            return
        a = inputs[0].detach()

        def on_grad(grad: Tensor) -> None:
            if self._recording:
                self._update_factor(layer.weight, "A", input_covariance(a, layer))
                self._update_factor(layer.weight, "G", output_grad_covariance(grad.detach()))

        output.register_hook(on_grad)

    def _update_factor(self, weight: Tensor, name: str, value: Tensor) -> None:
        state = self.state[weight]
        decay = self.param_groups[0]["stat_decay"]
        if name not in state:
            state[name] = value.clone()  # the first estimate is the empirical covariance itself
        else:
            state[name].mul_(decay).add_(value, alpha=1.0 - decay)

    @contextmanager
    def record_stats(self) -> Iterator[None]:
        """Backward passes inside this context update the factors A and G."""
        self._recording = True
        try:
            yield
        finally:
            self._recording = False

    # --- the step -----------------------------------------------------------------------------
    def _natural_gradient(self, layer: nn.Linear, refresh: bool, damping: float) -> Tensor:
        """G^-1 [dW | db] A^-1 for one layer, (out, in + 1) (or (out, in) without bias)."""
        state = self.state[layer.weight]
        if refresh or "QA" not in state:
            state["dA"], state["QA"] = _eigh(state["A"])
            state["dG"], state["QG"] = _eigh(state["G"])
        grad = layer.weight.grad
        if layer.bias is not None:
            grad = torch.cat([grad, layer.bias.grad.unsqueeze(1)], dim=1)
        v = state["QG"].T @ grad @ state["QA"]
        v = v / (state["dG"].clamp(min=0).unsqueeze(1) * state["dA"].clamp(min=0) + damping)
        return state["QG"] @ v @ state["QA"].T

    @torch.no_grad()
    def step(self, closure=None):  # type: ignore[override]
        group = self.param_groups[0]
        lr = group["lr"]
        meta = self.state["kfac"]
        refresh = meta["steps"] % group["inverse_every"] == 0
        updates: dict[Tensor, Tensor] = {}
        for layer in self.layers:
            if layer.weight.grad is None or "A" not in self.state[layer.weight]:
                continue
            nat = self._natural_gradient(layer, refresh, group["damping"])
            if layer.bias is not None:
                updates[layer.weight], updates[layer.bias] = nat[:, :-1], nat[:, -1]
            else:
                updates[layer.weight] = nat
        for p in group["params"]:
            if p.grad is not None and p not in updates:
                updates[p] = p.grad.clone()
        # Wu et al. 2017, Sec. 3.1: v.g estimates g^T F^-1 g, the quadratic KL of the step lr v
        vg = sum((updates[p] * p.grad).sum() for p in updates) * lr**2
        kl_clip = group["kl_clip"]
        if group["scale_trust_region"]:
            kl_clip = kl_clip * (lr / group["lr_ref"]) ** 2
        nu = min(1.0, float(torch.sqrt(kl_clip / vg.clamp(min=1e-12)))) if updates else 1.0
        for p, u in updates.items():
            buf = self.state[p].setdefault("momentum_buffer", torch.zeros_like(p))
            buf.mul_(group["momentum"]).add_(u * nu)
            p.add_(buf, alpha=-lr * (1.0 - group["momentum"]))
        meta["steps"] += 1
        meta["nu"] = nu
        return None
