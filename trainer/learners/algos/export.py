"""Export Rainbow, ACER and ACKTR models to ``seerl.policies`` specs + tensors (docs/bundle-format.md).

Mapping (module -> seerl tensor names):

- ACKTR: its policy is SB3's ``ActorCriticPolicy``, exported exactly like A2C
  (``trainer.learners.exporters.export_actor_critic``: categorical or gaussian head).
- ACER: ``features_extractor`` -> ``features``, ``trunk`` linears -> ``trunk.{i}``,
  ``action_net`` -> ``head.logits`` (categorical head; the Q head and pi_avg are training-only).
- Rainbow, always with the *mean* weights (mu) of noisy layers (what
  ``predict(deterministic=True)`` acts with):

  - dueling: the two streams are the ``dueling`` head, ``q_net.value[i]`` ->
    ``head.value.{i}`` and ``q_net.advantage[i]`` -> ``head.advantage.{i}`` (the last layer of
    each is its output: V (atoms) and A (n x atoms, row ``a * atoms + j``, the learner's own
    ``view(n, atoms)`` order)), with an empty trunk: ``{"type": "dueling", "atoms": K,
    "hidden": [...]}`` plus ``v_min``/``v_max`` when K > 1. The served head computes the
    learner's ``V + A - mean A`` and C51 mean, so its Q (and greedy action) is the learner's.
  - without dueling: ``q_net.q[:-1]`` -> ``trunk.{i}``; the last layer -> ``head.q``
    (``{"type": "qvalues", "quantiles": 1}``, atoms = 1) or ``head.logits`` (``{"type": "c51",
    "atoms": K, "v_min": ..., "v_max": ...}``, rows ``a * K + j``).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from trainer.learners.algos.rainbow import Rainbow
from trainer.learners.algos.rainbow_net import NoisyLinear
from trainer.learners.exporters import _activation, _features, export_actor_critic


def _finish(spec: dict, tensors: dict[str, Tensor]) -> tuple[dict, dict[str, Tensor]]:
    return spec, {k: v.detach().to(torch.float32).cpu().clone() for k, v in tensors.items()}


def _mean_weights(layer: nn.Linear | NoisyLinear) -> tuple[Tensor, Tensor]:
    return layer.weight, layer.bias  # a NoisyLinear keeps mu in weight/bias


def export_rainbow(model: Rainbow) -> tuple[dict, dict[str, Tensor]]:
    """(spec, tensors) of a Rainbow model's greedy policy, see the module docstring."""
    net = model.policy.q_net
    tensors: dict[str, Tensor] = {}
    spec = _features(net.features_extractor, bool(model.policy.normalize_images), tensors)
    support = net.support
    distribution = {"v_min": float(support[0]), "v_max": float(support[-1])}
    if net.dueling:
        for name in ("value", "advantage"):
            for i, layer in enumerate(getattr(net, name)):
                w, b = _mean_weights(layer)
                tensors[f"head.{name}.{i}.weight"], tensors[f"head.{name}.{i}.bias"] = w, b
        spec["trunk"] = {"hidden": [], "activation": "relu"}
        spec["head"] = {
            "type": "dueling",
            "atoms": int(net.atoms),
            "hidden": [int(h) for h in net.net_arch],
        }
        if net.atoms > 1:
            spec["head"].update(distribution)
        return _finish(spec, tensors)
    *hidden, out = net.q
    for i, layer in enumerate(hidden):
        tensors[f"trunk.{i}.weight"], tensors[f"trunk.{i}.bias"] = _mean_weights(layer)
    spec["trunk"] = {"hidden": [int(layer.out_features) for layer in hidden], "activation": "relu"}
    if net.atoms == 1:
        spec["head"] = {"type": "qvalues", "quantiles": 1}
        tensors["head.q.weight"], tensors["head.q.bias"] = _mean_weights(out)
    else:
        spec["head"] = {"type": "c51", "atoms": int(net.atoms), **distribution}
        tensors["head.logits.weight"], tensors["head.logits.bias"] = _mean_weights(out)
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
    return export_actor_critic(model)
