"""Export Rainbow, ACER and ACKTR models to ``seerl.policies`` specs + tensors (DESIGN §6).

Mapping (module -> seerl tensor names):

- ACKTR: its policy is SB3's ``ActorCriticPolicy``, exported exactly like A2C
  (``trainer.export.export_policy(model, "a2c")``: categorical or gaussian head).
- ACER: ``features_extractor`` -> ``features``, ``trunk`` linears -> ``trunk.{i}``,
  ``action_net`` -> ``head.logits`` (categorical head; the Q head and pi_avg are training-only).
- Rainbow: ``q_net.hidden`` -> ``trunk.{i}`` and ``q_net.out`` -> the head, using the *mean*
  weights (mu) of noisy layers (what ``predict(deterministic=True)`` acts with). The dueling
  combination is folded exactly into one layer: the streams share the trunk and split only in
  ``out`` (rows ``[V (atoms); A (n x atoms)]``), and V + A_a - mean_b A_b is linear in the last
  hidden layer h, so per action a and atom j::

      W_logit[a, j] = W_v[j] + W_a[a, j] - mean_b W_a[b, j]   (same for the biases)

  - ``atoms == 1`` (expected-value Rainbow): the logits are Q -> head
    ``{"type": "qvalues", "quantiles": 1}`` with ``head.q`` (n, H). Exact.
  - ``atoms > 1`` (C51): Q(s, a) = sum_j softmax_j(logit[a, :]) z_j is not linear in h, so it
    needs a new head type, proposed here for ``seerl.policies`` (the lead adds it):
    ``{"type": "c51", "atoms": K, "v_min": v_min, "v_max": v_max}`` with ``head.logits.weight``
    (n K, H) and ``head.logits.bias`` (n K,) in action-major order (row ``a * K + j``, as the
    qvalues head's quantiles), support z_j = linspace(v_min, v_max, K), and
    ``Q = (softmax(logits.view(N, n, K), -1) * z).sum(-1)``; ``PolicyOutput(action=Q.argmax(-1),
    logits=Q)``. :func:`c51_q_values` is that forward (the reference the tests use).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from trainer.algos.rainbow import Rainbow
from trainer.export import _activation, _features, export_policy


def _finish(spec: dict, tensors: dict[str, Tensor]) -> tuple[dict, dict[str, Tensor]]:
    return spec, {k: v.detach().to(torch.float32).cpu().clone() for k, v in tensors.items()}


def fold_dueling(weight: Tensor, bias: Tensor, n_actions: int, atoms: int) -> tuple[Tensor, Tensor]:
    """Rows [V (atoms); A (n x atoms)] -> per-action logit rows (n atoms): V + A - mean A."""
    w_v, w_a = weight[:atoms], weight[atoms:].view(n_actions, atoms, -1)
    b_v, b_a = bias[:atoms], bias[atoms:].view(n_actions, atoms)
    w = w_v.unsqueeze(0) + w_a - w_a.mean(dim=0, keepdim=True)  # (n, atoms, H)
    b = b_v.unsqueeze(0) + b_a - b_a.mean(dim=0, keepdim=True)  # (n, atoms)
    return w.reshape(n_actions * atoms, -1), b.reshape(-1)


def export_rainbow(model: Rainbow) -> tuple[dict, dict[str, Tensor]]:
    """(spec, tensors) of a Rainbow model's greedy policy, see the module docstring."""
    net = model.policy.q_net
    tensors: dict[str, Tensor] = {}
    spec = _features(net.features_extractor, bool(model.policy.normalize_images), tensors)
    for i, layer in enumerate(net.hidden):  # NoisyLinear keeps mu in weight/bias
        tensors[f"trunk.{i}.weight"], tensors[f"trunk.{i}.bias"] = layer.weight, layer.bias
    weight, bias = net.out.weight, net.out.bias
    if net.dueling:
        weight, bias = fold_dueling(weight, bias, net.n_actions, net.atoms)
    spec["trunk"] = {
        "hidden": [int(layer.out_features) for layer in net.hidden],
        "activation": "relu",
    }
    if net.atoms == 1:
        spec["head"] = {"type": "qvalues", "quantiles": 1}
        tensors["head.q.weight"], tensors["head.q.bias"] = weight, bias
    else:
        support = net.support
        spec["head"] = {
            "type": "c51",
            "atoms": int(net.atoms),
            "v_min": float(support[0]),
            "v_max": float(support[-1]),
        }
        tensors["head.logits.weight"], tensors["head.logits.bias"] = weight, bias
    return _finish(spec, tensors)


def export_acer(model) -> tuple[dict, dict[str, Tensor]]:
    """(spec, tensors) of an ACER model: trunk + categorical head over the policy logits."""
    policy = model.policy
    tensors: dict[str, Tensor] = {}
    spec = _features(policy.features_extractor, bool(policy.normalize_images), tensors)
    linears = [m for m in policy.trunk if isinstance(m, nn.Linear)]
    for i, layer in enumerate(linears):
        tensors[f"trunk.{i}.weight"], tensors[f"trunk.{i}.bias"] = layer.weight, layer.bias
    spec["trunk"] = {
        "hidden": [int(layer.out_features) for layer in linears],
        "activation": _activation(policy.trunk),
    }
    spec["head"] = {"type": "categorical"}
    tensors["head.logits.weight"] = policy.action_net.weight
    tensors["head.logits.bias"] = policy.action_net.bias
    return _finish(spec, tensors)


def export_acktr(model) -> tuple[dict, dict[str, Tensor]]:
    """(spec, tensors) of an ACKTR model: exactly A2C's mapping."""
    return export_policy(model, "a2c")


def c51_q_values(spec: dict, tensors: dict[str, Tensor], obs: Tensor) -> Tensor:
    """Reference forward of the proposed ``c51`` head over a flatten-features MLP trunk.

    obs (N, obs_dim) -> Q (N, n_actions). Mirrors what ``seerl.policies`` would compute.
    """
    if spec["features"]["type"] != "flatten":
        raise ValueError("the reference c51 forward covers flatten features only")
    act = {"relu": torch.relu, "tanh": torch.tanh}[spec["trunk"]["activation"]]
    x = obs.float().flatten(1)
    for i in range(len(spec["trunk"]["hidden"])):
        x = act(nn.functional.linear(x, tensors[f"trunk.{i}.weight"], tensors[f"trunk.{i}.bias"]))
    head = spec["head"]
    atoms = int(head["atoms"])
    logits = nn.functional.linear(x, tensors["head.logits.weight"], tensors["head.logits.bias"])
    support = torch.linspace(float(head["v_min"]), float(head["v_max"]), atoms)
    return (logits.view(x.shape[0], -1, atoms).softmax(-1) * support).sum(-1)


EXTRA_EXPORTERS = {"rainbow": export_rainbow, "acer": export_acer, "acktr": export_acktr}
