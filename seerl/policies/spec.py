"""The policy spec (``manifest["policy"]``, see ``seerl.policies``), validated, and its helpers."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from seerl.policies.heads import DISCRETE_HEADS, HEADS, layer_widths, positive_int
from seerl.spaces import BoxSpace, DiscreteSpace, Space

FEATURE_TYPES = ("flatten", "nature_cnn")
ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}
# Nature CNN conv stack: (out_channels, kernel, stride) per layer.
NATURE_CONVS = ((32, 8, 4), (64, 4, 2), (64, 3, 1))


@dataclass(frozen=True)
class PolicySpec:
    """Validated architecture spec, see ``seerl.policies``."""

    features: str
    features_dim: int
    image_scale: float | None
    hidden: tuple[int, ...]
    activation: str
    head: str
    head_params: dict

    @classmethod
    def from_json(cls, spec: dict) -> PolicySpec:
        try:
            features = spec.get("features", {"type": "flatten"})
            trunk = spec.get("trunk", {"hidden": [], "activation": "relu"})
            head = dict(spec["head"])
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            raise ValueError(
                f"policy spec needs 'features', 'trunk' and 'head' objects: {exc}"
            ) from exc
        if not isinstance(features, dict) or not isinstance(trunk, dict):
            raise ValueError("policy spec needs 'features', 'trunk' and 'head' objects")
        ftype = features.get("type")
        if ftype not in FEATURE_TYPES:
            raise ValueError(f"unknown features type {ftype!r}; expected one of {FEATURE_TYPES}")
        htype = head.pop("type", None)
        if htype not in HEADS:
            raise ValueError(f"unknown head type {htype!r}; expected one of {tuple(HEADS)}")
        activation = trunk.get("activation", "relu")
        if activation not in ACTIVATIONS:
            raise ValueError(
                f"unknown activation {activation!r}; expected one of {sorted(ACTIVATIONS)}"
            )
        scale = spec.get("image_scale")
        return cls(
            features=ftype,
            features_dim=positive_int(features.get("features_dim", 512), "features_dim"),
            image_scale=float(scale) if scale else None,
            hidden=layer_widths(trunk.get("hidden", []), "trunk hidden"),
            activation=activation,
            head=htype,
            head_params=head,
        )

    def to_json(self) -> dict:
        features: dict = {"type": self.features}
        if self.features == "nature_cnn":
            features["features_dim"] = self.features_dim
        return {
            "features": features,
            "image_scale": self.image_scale,
            "trunk": {"hidden": list(self.hidden), "activation": self.activation},
            "head": {"type": self.head, **self.head_params},
        }

    @property
    def discrete(self) -> bool:
        return HEADS[self.head].discrete

    @property
    def quantiles(self) -> int:
        return int(self.head_params.get("quantiles", 1))


def obs_dim(obs_space: Space) -> int:
    """Flat size of one observation (a discrete observation is one-hot encoded, as in SB3)."""
    if isinstance(obs_space, DiscreteSpace):
        return obs_space.n
    return obs_space.size


def action_dim(action_space: Space) -> int:
    """Number of head outputs per quantile: n actions, or the flat size of the box."""
    return action_space.n if isinstance(action_space, DiscreteSpace) else action_space.size


def check_compatible(spec: PolicySpec, obs_space: Space, action_space: Space) -> None:
    """Refuse a spec whose head does not fit the action space or whose features misfit the obs."""
    if spec.discrete != isinstance(action_space, DiscreteSpace):
        raise ValueError(
            f"head {spec.head!r} does not fit a {action_space.type} action space; "
            f"discrete actions need one of {DISCRETE_HEADS}"
        )
    if spec.features == "nature_cnn" and (
        not isinstance(obs_space, BoxSpace) or len(obs_space.shape) != 3
    ):
        raise ValueError("nature_cnn features need (C, H, W) image observations")
    if spec.features == "nature_cnn" and nature_cnn_flat_dim(obs_space.shape) < 1:
        raise ValueError(
            f"observations of shape {tuple(obs_space.shape)} are too small for the nature_cnn "
            "convolutions (84 x 84 images are what they are made for)"
        )


def preprocess(obs: Tensor, spec: PolicySpec, obs_space: Space) -> Tensor:
    """Observation (N, *shape) -> float tensor: one-hot for discrete, scaled images, float32."""
    if isinstance(obs_space, DiscreteSpace):
        return nn.functional.one_hot(obs.long(), obs_space.n).float()
    x = obs.float()
    if spec.image_scale:
        x = x / spec.image_scale
    return x


def nature_cnn_flat_dim(obs_shape: tuple[int, ...]) -> int:
    """Size of the Nature CNN's flattened conv output for (C, H, W) observations."""
    _, h, w = obs_shape
    for _, k, s in NATURE_CONVS:
        h, w = (h - k) // s + 1, (w - k) // s + 1
    return NATURE_CONVS[-1][0] * h * w


def box_bounds(action_space: Space) -> tuple[Tensor, Tensor] | None:
    if isinstance(action_space, BoxSpace):
        low = torch.as_tensor(action_space.low.ravel(), dtype=torch.float32)
        high = torch.as_tensor(action_space.high.ravel(), dtype=torch.float32)
        return low, high
    return None
