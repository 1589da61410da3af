"""One member's network (the reference forward), rebuilt from its spec and safetensors weights."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from seerl.policies.heads import HEADS, Bounds, PolicyOutput
from seerl.policies.spec import (
    ACTIVATIONS,
    NATURE_CONVS,
    PolicySpec,
    action_dim,
    box_bounds,
    check_compatible,
    nature_cnn_flat_dim,
    obs_dim,
    preprocess,
)
from seerl.spaces import Space


class _Features(nn.Module):
    def __init__(self, spec: PolicySpec, obs_space: Space) -> None:
        super().__init__()
        self.kind = spec.features
        if self.kind == "nature_cnn":
            channels = obs_space.shape[0]
            for i, (out, k, s) in enumerate(NATURE_CONVS):
                setattr(self, f"conv{i}", nn.Conv2d(channels, out, k, stride=s))
                channels = out
            flat = nature_cnn_flat_dim(obs_space.shape)
            self.linear = nn.Linear(flat, spec.features_dim)
            self.out_dim = spec.features_dim
        else:
            self.out_dim = obs_dim(obs_space)

    def forward(self, x: Tensor) -> Tensor:
        if self.kind == "nature_cnn":
            for i in range(len(NATURE_CONVS)):
                x = torch.relu(getattr(self, f"conv{i}")(x))
            return torch.relu(self.linear(x.flatten(1)))
        return x.flatten(1)


class _HeadModule(nn.Module):
    """One member's head: the layers its :class:`~seerl.policies.heads.Head` record names.

    A dotted layer name (``value.0``) becomes a nested module, so the state-dict names are the
    record's ``head.{name}.weight``/``bias``.
    """

    support: Tensor | None

    def __init__(self, spec: PolicySpec, in_dim: int, action_space: Space) -> None:
        super().__init__()
        head, d = HEADS[spec.head], action_dim(action_space)
        for name, (i, o) in head.linears(spec, in_dim, d).items():
            *parents, leaf = name.split(".")
            parent: nn.Module = self
            for part in parents:
                if not hasattr(parent, part):
                    parent.add_module(part, nn.ModuleDict())
                parent = parent.get_submodule(part)
            parent.add_module(leaf, nn.Linear(i, o))
        for name, size in head.vectors(d).items():
            self.register_parameter(name, nn.Parameter(torch.zeros(size)))
        self.register_buffer("support", head.support(spec), persistent=False)
        self._activation = ACTIVATIONS[spec.activation]()

    def linear(self, name: str, x: Tensor) -> Tensor:
        return self.get_submodule(name)(x)

    def vector(self, name: str) -> Tensor:
        return self.get_parameter(name)

    def activation(self, x: Tensor) -> Tensor:
        return self._activation(x)


class MemberPolicy(nn.Module):
    """One exported policy: ``forward(obs)`` returns a :class:`PolicyOutput` for a batch.

    ``obs`` must already be normalised when the bundle uses observation normalisation.
    """

    bounds: Bounds

    def __init__(self, spec: PolicySpec | dict, obs_space: Space, action_space: Space) -> None:
        super().__init__()
        self.spec = spec if isinstance(spec, PolicySpec) else PolicySpec.from_json(spec)
        check_compatible(self.spec, obs_space, action_space)
        self.obs_space, self.action_space = obs_space, action_space
        self.features = _Features(self.spec, obs_space)
        layers, width = [], self.features.out_dim
        for h in self.spec.hidden:
            layers.append(nn.Linear(width, h))
            width = h
        self.trunk = nn.ModuleList(layers)
        self.act = ACTIVATIONS[self.spec.activation]()
        self.head = _HeadModule(self.spec, width, action_space)
        self.bounds = box_bounds(action_space)

    def forward(self, obs: Tensor) -> PolicyOutput:
        x = self.features(preprocess(obs, self.spec, self.obs_space))
        for layer in self.trunk:
            x = self.act(layer(x))
        forward = HEADS[self.spec.head].forward
        return forward(self.spec, self.head, x, self.bounds, tuple(self.action_space.shape))


def build_member(
    spec: PolicySpec | dict,
    obs_space: Space,
    action_space: Space,
    tensors: dict[str, Tensor],
) -> MemberPolicy:
    """Rebuild one member from its spec and safetensors weights; names must match exactly."""
    policy = MemberPolicy(spec, obs_space, action_space)
    expected = set(policy.state_dict())
    missing, unexpected = expected - set(tensors), set(tensors) - expected
    if missing or unexpected:
        raise ValueError(
            f"member weights do not fit the policy spec: missing {sorted(missing)}, "
            f"unexpected {sorted(unexpected)}"
        )
    for name, param in policy.state_dict().items():
        if tuple(tensors[name].shape) != tuple(param.shape):
            raise ValueError(
                f"tensor {name!r} has shape {tuple(tensors[name].shape)}, "
                f"the spec expects {tuple(param.shape)}"
            )
    policy.load_state_dict({k: v.float() for k, v in tensors.items()})
    return policy.eval()
