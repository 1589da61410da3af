"""K-FAC natural-gradient optimiser for ``nn.Linear`` (Martens & Grosse 2015) and ``nn.Conv2d``
layers (KFC, Grosse & Martens 2016), with the trust-region step size of ACKTR (Wu et al. 2017,
Sec. 3.1-3.2).

For a linear layer s = W a (bias folded in as a trailing 1 on a), the Fisher block is
approximated as A (x) G with A = E[a a^T] and G = E[g g^T], g = dlog p / ds the per-sample
gradient of the model's log-likelihood with respect to the pre-activation.

A conv layer is a linear layer applied at every output location t of the set T (|T| = Oh Ow)
to the expanded patch a_t (the C kh kw inputs under the kernel, plus the trailing 1), so its
weight is the (out, C kh kw + 1) matrix ``[weight.view(out, -1) | bias]``. Under KFC's
assumptions (independent activations and derivatives, spatial homogeneity, spatially
uncorrelated derivatives) its Fisher block is Omega (x) Gamma with Omega = E[sum_t a_t a_t^T]
and Gamma = (1/|T|) E[sum_t g_t g_t^T] (Grosse & Martens 2016, Sec. 3). The |T| is moved from
Omega to Gamma, as in the ACKTR code (OpenAI Baselines / ikostrikov's pytorch-a2c-ppo-acktr):
A = E[a_t a_t^T] averaged over samples and locations, G = E[sum_t g_t g_t^T] = |T| times the
average over locations; A (x) G is the same product, and the damping below sees only products.

The natural gradient of either kind of layer is G^-1 dW A^-1, computed through
eigendecompositions with damping added to the products of the factors' eigenvalues, i.e.
(A (x) G + damping I)^-1 vec(dW) (as in Wu et al. 2017 / OpenAI Baselines).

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

Conv layers need ``groups=1`` and zero padding given as numbers (what SB3's Nature CNN uses);
other conv layers are refused when the optimiser is built.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import cast

import torch
from torch import Tensor, nn
from torch.nn import functional as F

KFACLayer = nn.Linear | nn.Conv2d


def _with_bias_column(a: Tensor, layer: KFACLayer) -> Tensor:
    if layer.bias is None:
        return a
    return torch.cat([a, a.new_ones(a.shape[0], 1)], dim=1)


def check_conv(layer: nn.Conv2d) -> None:
    """Refuse a conv layer whose patches :func:`conv_patches` cannot expand."""
    if layer.groups != 1 or layer.padding_mode != "zeros" or isinstance(layer.padding, str):
        raise ValueError(
            f"K-FAC handles Conv2d layers with groups=1 and numeric zero padding; got "
            f"groups={layer.groups}, padding={layer.padding!r}, padding_mode={layer.padding_mode!r}"
        )


def conv_patches(a: Tensor, layer: nn.Conv2d) -> Tensor:
    """Conv input (N, C, H, W) -> expanded patches (N Oh Ow, C kh kw), one row per sample and
    output location, columns in ``weight.view(out, -1)`` order (channel, then kernel row, col)."""
    # check_conv refused string padding ("same"/"valid"), so it is a tuple of ints here
    padding = cast(tuple[int, ...], layer.padding)
    cols = F.unfold(
        a, layer.kernel_size, dilation=layer.dilation, padding=padding, stride=layer.stride
    )  # (N, C kh kw, Oh Ow)
    return cols.transpose(1, 2).reshape(-1, cols.shape[1])


def input_covariance(a: Tensor, layer: KFACLayer) -> Tensor:
    """A with the homogeneous coordinate. Linear: (1/N) sum_n a_n a_n^T, (in + 1, in + 1).
    Conv: the mean over samples and output locations of a_t a_t^T, (C kh kw + 1, C kh kw + 1)."""
    rows = conv_patches(a, layer) if isinstance(layer, nn.Conv2d) else a.reshape(-1, a.shape[-1])
    rows = _with_bias_column(rows, layer)
    return rows.T @ rows / rows.shape[0]


def output_grad_covariance(grad_output: Tensor, conv: bool = False) -> Tensor:
    """G = (1/N) sum_n g_n g_n^T of per-sample gradients g_n = N dL/ds_n (L is a batch mean).

    Conv (``grad_output`` (N, out, Oh, Ow)): G = (1/N) sum_n sum_t g_nt g_nt^T, i.e. |T| times
    the mean over samples and locations (see the module docstring), (out, out).
    """
    if conv:
        n = grad_output.shape[0]
        g = grad_output.permute(0, 2, 3, 1).reshape(-1, grad_output.shape[1]) * n
        return g.T @ g / n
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
    """K-FAC with ACKTR's trust region over the ``nn.Linear`` and ``nn.Conv2d`` layers of ``model``.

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
        self.layers: list[KFACLayer] = [
            m for m in model.modules() if isinstance(m, (nn.Linear, nn.Conv2d))
        ]
        for layer in self.layers:
            if isinstance(layer, nn.Conv2d):
                check_conv(layer)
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
        # torch types the state by parameter, but any hashable key works: this one holds the count
        self.state["kfac"] = {"steps": 0}  # type: ignore[index]

    # --- factor statistics ------------------------------------------------------------------
    def _on_forward(self, layer: KFACLayer, inputs: tuple[Tensor, ...], output: Tensor) -> None:
        """Keep the layer input and hook the output's gradient (fires on every backward pass;
        only passes inside :meth:`record_stats` update the factors)."""
        if not (torch.is_grad_enabled() and output.requires_grad):
            return
        a = inputs[0].detach()
        conv = isinstance(layer, nn.Conv2d)

        def on_grad(grad: Tensor) -> None:
            if self._recording:
                self._update_factor(layer.weight, "A", input_covariance(a, layer))
                self._update_factor(layer.weight, "G", output_grad_covariance(grad.detach(), conv))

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
    def _natural_gradient(self, layer: KFACLayer, refresh: bool, damping: float) -> Tensor:
        """G^-1 [dW | db] A^-1 for one layer, (out, in + 1) (or (out, in) without bias); a conv
        layer's dW is its (out, C kh kw) matrix ``weight.grad.view(out, -1)``."""
        state = self.state[layer.weight]
        if refresh or "QA" not in state:
            state["dA"], state["QA"] = _eigh(state["A"])
            state["dG"], state["QG"] = _eigh(state["G"])
        # called from step(), after the backward pass filled the gradients
        assert layer.weight.grad is not None
        grad = layer.weight.grad.reshape(layer.weight.shape[0], -1)
        if layer.bias is not None:
            assert layer.bias.grad is not None
            grad = torch.cat([grad, layer.bias.grad.unsqueeze(1)], dim=1)
        v = state["QG"].T @ grad @ state["QA"]
        v = v / (state["dG"].clamp(min=0).unsqueeze(1) * state["dA"].clamp(min=0) + damping)
        return state["QG"] @ v @ state["QA"].T

    @torch.no_grad()
    def step(self, closure=None):
        group = self.param_groups[0]
        lr = group["lr"]
        meta = self.state["kfac"]  # type: ignore[index]
        refresh = meta["steps"] % group["inverse_every"] == 0
        updates: dict[Tensor, Tensor] = {}
        for layer in self.layers:
            if layer.weight.grad is None or "A" not in self.state[layer.weight]:
                continue
            nat = self._natural_gradient(layer, refresh, group["damping"])
            if layer.bias is not None:
                updates[layer.bias], nat = nat[:, -1], nat[:, :-1]
            updates[layer.weight] = nat.reshape(layer.weight.shape)
        for p in group["params"]:
            if p.grad is not None and p not in updates:
                updates[p] = p.grad.clone()
        # Wu et al. 2017, Sec. 3.1: v.g estimates g^T F^-1 g, the quadratic KL of the step lr v
        vg = torch.zeros(())
        for p, u in updates.items():
            assert p.grad is not None  # every update comes from a gradient
            vg = vg + (u * p.grad).sum()
        vg = vg * lr**2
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
