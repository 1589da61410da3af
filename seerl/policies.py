"""Policy networks a bundle can hold, rebuilt from a JSON architecture spec and safetensors weights.

The architecture spec (``manifest["policy"]``) is plain JSON::

    {
      "features": {"type": "flatten"}                       # vector observations
                | {"type": "nature_cnn", "features_dim": 512},  # (C, 84, 84) images, Mnih et al. 2015
      "image_scale": 255.0 | null,   # divide observations by this first (uint8 images)
      "trunk": {"hidden": [64, 64], "activation": "tanh" | "relu"},
      "head": {"type": "categorical"}            # logits -> argmax         (A2C/PPO/TRPO discrete)
            | {"type": "gaussian"}               # mean, state-free log_std (A2C/PPO/TRPO box)
            | {"type": "squashed_gaussian",      # tanh(mean), state-dep. log_std (SAC)
               "log_std_min": -20.0, "log_std_max": 2.0}
            | {"type": "deterministic",          # tanh(actor(s))           (TD3/DDPG)
               "exploration_sigma": 0.1}
            | {"type": "qvalues", "quantiles": 1} # Q (mean over quantiles)  (DQN/QR-DQN/Rainbow)
            | {"type": "c51", "atoms": 51,       # Q = sum_j softmax_j z_j   (Rainbow, one stream)
               "v_min": -10.0, "v_max": 10.0}
            | {"type": "dueling", "atoms": 51,   # two-stream dueling Q      (Rainbow)
               "v_min": -10.0, "v_max": 10.0,    #   (no support when atoms is 1)
               "hidden": [512]}                  #   each stream's hidden widths
    }

Tensor names (torch ``nn.Linear``/``nn.Conv2d`` layouts, ``weight`` is (out, in)):
``features.conv{0,1,2}.{weight,bias}``, ``features.linear.{weight,bias}`` (nature_cnn only),
``trunk.{i}.{weight,bias}``, and per head: categorical ``head.logits.*``; gaussian ``head.mean.*``
plus ``head.log_std`` (d,); squashed_gaussian ``head.mean.*`` and ``head.log_std.*``;
deterministic ``head.action.*``; qvalues ``head.q.*`` with n_actions * quantiles outputs
(quantile-major per action: index ``a * quantiles + j``); c51 ``head.logits.*`` with n_actions *
atoms outputs (index ``a * atoms + j``); dueling ``head.value.{i}.*`` and ``head.advantage.{i}.*``
for i = 0..len(hidden), the last layer of each giving V (atoms) and A (n_actions * atoms, index
``a * atoms + j``), hidden layers with the trunk's activation. The dueling head computes, per
atom, logit = V + A_a - mean_b A_b (Wang et al. 2016, Eq. 9), then Q as the c51 head does (or
Q = logit with one atom). It is a head of its own, not a c51 variant: the c51 head of earlier
exports (the dueling combination folded into one layer) keeps its meaning.

Actions come out in the env's units: box heads in [-1, 1] (squashed, deterministic) are rescaled to
[low, high]; the gaussian mean is clipped to [low, high] (what SB3's ``predict`` does).

:class:`MemberPolicy` is the plain one-member network (the reference); ``seerl.ensemble`` stacks m
of them into one fused forward.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

from seerl.spaces import BoxSpace, DiscreteSpace, Space

HEAD_TYPES = (
    "categorical",
    "gaussian",
    "squashed_gaussian",
    "deterministic",
    "qvalues",
    "c51",
    "dueling",
)
FEATURE_TYPES = ("flatten", "nature_cnn")
ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}
DISCRETE_HEADS = ("categorical", "qvalues", "c51", "dueling")
# Nature CNN conv stack: (out_channels, kernel, stride) per layer.
NATURE_CONVS = ((32, 8, 4), (64, 4, 2), (64, 3, 1))


class PolicyOutput(NamedTuple):
    """What a policy (or, with a leading member axis, an ensemble) computes for a batch.

    ``action`` (N,) int64 for discrete, (N, *action_shape) float32 for box, in env units.
    ``logits``: categorical logits or Q-values (N, n) — ``softmax`` gives the action distribution.
    ``mean``/``log_std``: the Gaussian's parameters (pre-squash for SAC), (N, d).
    """

    action: Tensor
    logits: Tensor | None = None
    mean: Tensor | None = None
    log_std: Tensor | None = None


@dataclass(frozen=True)
class PolicySpec:
    """Validated architecture spec, see the module docstring."""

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
        except (AttributeError, KeyError, TypeError) as exc:
            raise ValueError(
                f"policy spec needs 'features', 'trunk' and 'head' objects: {exc}"
            ) from exc
        ftype = features.get("type")
        if ftype not in FEATURE_TYPES:
            raise ValueError(f"unknown features type {ftype!r}; expected one of {FEATURE_TYPES}")
        htype = head.pop("type", None)
        if htype not in HEAD_TYPES:
            raise ValueError(f"unknown head type {htype!r}; expected one of {HEAD_TYPES}")
        activation = trunk.get("activation", "relu")
        if activation not in ACTIVATIONS:
            raise ValueError(
                f"unknown activation {activation!r}; expected one of {sorted(ACTIVATIONS)}"
            )
        scale = spec.get("image_scale")
        return cls(
            features=ftype,
            features_dim=int(features.get("features_dim", 512)),
            image_scale=float(scale) if scale else None,
            hidden=tuple(int(h) for h in trunk.get("hidden", [])),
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
        return self.head in DISCRETE_HEADS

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


def finish_action(raw: Tensor, spec: PolicySpec, bounds: tuple[Tensor, Tensor] | None) -> Tensor:
    """Head output (..., d) -> action in env units, see the module docstring."""
    if spec.head in ("squashed_gaussian", "deterministic"):
        low, high = bounds  # type: ignore[misc]
        squashed = torch.tanh(raw) if spec.head == "squashed_gaussian" else raw
        return low + 0.5 * (squashed + 1.0) * (high - low)
    low, high = bounds  # type: ignore[misc]
    return torch.maximum(torch.minimum(raw, high), low)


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


def c51_atoms(spec: PolicySpec) -> int:
    atoms = int(spec.head_params.get("atoms", 0))
    if atoms < 2:
        raise ValueError(f"a c51 head needs atoms >= 2, got {atoms}")
    return atoms


def _support(spec: PolicySpec, atoms: int) -> Tensor:
    try:
        v_min, v_max = float(spec.head_params["v_min"]), float(spec.head_params["v_max"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(
            f"a {spec.head} head with atoms > 1 needs numbers v_min and v_max"
        ) from exc
    if not v_min < v_max:
        raise ValueError(f"a {spec.head} head needs v_min < v_max, got {v_min}, {v_max}")
    return torch.linspace(v_min, v_max, atoms)


def c51_support(spec: PolicySpec) -> Tensor:
    """z_j = linspace(v_min, v_max, atoms) of a c51 head (Bellemare et al. 2017)."""
    return _support(spec, c51_atoms(spec))


def c51_q(logits: Tensor, support: Tensor) -> Tensor:
    """(..., n * atoms) action-major logits -> Q (..., n) = sum_j softmax_j(logits[a]) z_j."""
    probs = logits.view(*logits.shape[:-1], -1, support.numel()).softmax(-1)
    return (probs * support).sum(-1)


def dueling_shape(spec: PolicySpec) -> tuple[int, tuple[int, ...]]:
    """(atoms, each stream's hidden widths) of a dueling head, validated."""
    atoms, hidden = spec.head_params.get("atoms", 1), spec.head_params.get("hidden", [])
    if isinstance(atoms, bool) or not isinstance(atoms, int) or atoms < 1:
        raise ValueError(f"a dueling head needs an integer atoms >= 1, got {atoms!r}")
    if not isinstance(hidden, (list, tuple)) or not all(
        isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in hidden
    ):
        raise ValueError(f"a dueling head needs hidden: a list of positive widths, got {hidden!r}")
    return atoms, tuple(hidden)


def dueling_support(spec: PolicySpec) -> Tensor | None:
    """The atoms' values z_j of a dueling head, None for expected-value Q (one atom)."""
    atoms, _ = dueling_shape(spec)
    return _support(spec, atoms) if atoms > 1 else None


def dueling_q(value: Tensor, advantage: Tensor, support: Tensor | None) -> Tensor:
    """Stream outputs value (..., atoms), advantage (..., n * atoms) -> Q (..., n).

    Per atom j: logit[a, j] = V_j + A[a, j] - mean_b A[b, j] (Wang et al. 2016, Eq. 9); then
    Q = sum_j softmax_j(logit[a]) z_j (Bellemare et al. 2017), or Q = logit with one atom.
    """
    atoms = value.shape[-1]
    adv = advantage.view(*advantage.shape[:-1], -1, atoms)  # (..., n, atoms)
    logits = value.unsqueeze(-2) + adv - adv.mean(dim=-2, keepdim=True)
    if support is None:
        return logits.squeeze(-1)
    return (logits.softmax(-1) * support).sum(-1)


def _stream(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> nn.ModuleList:
    widths = [in_dim, *hidden, out_dim]
    return nn.ModuleList(nn.Linear(i, o) for i, o in itertools.pairwise(widths))


class _Head(nn.Module):
    # registered buffer (c51, dueling heads); a parameter (gaussian) or a layer (squashed)
    support: Tensor
    log_std: nn.Parameter | nn.Linear

    def __init__(self, spec: PolicySpec, in_dim: int, action_space: Space) -> None:
        super().__init__()
        d = action_dim(action_space)
        if spec.head == "categorical":
            self.logits = nn.Linear(in_dim, d)
        elif spec.head == "gaussian":
            self.mean = nn.Linear(in_dim, d)
            self.log_std = nn.Parameter(torch.zeros(d))
        elif spec.head == "squashed_gaussian":
            self.mean = nn.Linear(in_dim, d)
            self.log_std = nn.Linear(in_dim, d)
        elif spec.head == "deterministic":
            self.action = nn.Linear(in_dim, d)
        elif spec.head == "c51":
            self.logits = nn.Linear(in_dim, d * c51_atoms(spec))
            self.register_buffer("support", c51_support(spec), persistent=False)
        elif spec.head == "dueling":
            atoms, hidden = dueling_shape(spec)
            self.value = _stream(in_dim, hidden, atoms)
            self.advantage = _stream(in_dim, hidden, d * atoms)
            self.act = ACTIVATIONS[spec.activation]()
            self.register_buffer("support", dueling_support(spec), persistent=False)
        else:
            self.q = nn.Linear(in_dim, d * spec.quantiles)


class MemberPolicy(nn.Module):
    """One exported policy: ``forward(obs)`` returns a :class:`PolicyOutput` for a batch.

    ``obs`` must already be normalised when the bundle uses observation normalisation.
    """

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
        self.head = _Head(self.spec, width, action_space)
        self.bounds = box_bounds(action_space)

    def forward(self, obs: Tensor) -> PolicyOutput:
        x = self.features(preprocess(obs, self.spec, self.obs_space))
        for layer in self.trunk:
            x = self.act(layer(x))
        return head_output(self.spec, self.head, x, self.action_space, self.bounds)


def head_output(
    spec: PolicySpec, head: _Head, x: Tensor, action_space: Space, bounds
) -> PolicyOutput:
    """Apply one member's head to its trunk output (N, width)."""
    shape = tuple(action_space.shape)
    if spec.head == "categorical":
        logits = head.logits(x)
        return PolicyOutput(action=logits.argmax(-1), logits=logits)
    if spec.head == "qvalues":
        q = head.q(x).view(x.shape[0], -1, spec.quantiles).mean(-1)
        return PolicyOutput(action=q.argmax(-1), logits=q)
    if spec.head == "c51":
        q = c51_q(head.logits(x), head.support)
        return PolicyOutput(action=q.argmax(-1), logits=q)
    if spec.head == "dueling":

        def run(stream: nn.ModuleList) -> Tensor:
            h = x
            for layer in stream[:-1]:
                h = head.act(layer(h))
            return stream[-1](h)

        q = dueling_q(run(head.value), run(head.advantage), head.support)
        return PolicyOutput(action=q.argmax(-1), logits=q)
    if spec.head == "gaussian":
        mean = head.mean(x)
        action = finish_action(mean, spec, bounds).reshape(-1, *shape)
        assert isinstance(head.log_std, nn.Parameter)  # the gaussian head's state-free log std
        return PolicyOutput(action=action, mean=mean, log_std=head.log_std.expand_as(mean))
    if spec.head == "squashed_gaussian":
        mean = head.mean(x)
        assert isinstance(head.log_std, nn.Linear)  # the squashed head's state-dependent log std
        log_std = head.log_std(x).clamp(
            float(spec.head_params.get("log_std_min", -20.0)),
            float(spec.head_params.get("log_std_max", 2.0)),
        )
        action = finish_action(mean, spec, bounds).reshape(-1, *shape)
        return PolicyOutput(action=action, mean=mean, log_std=log_std)
    raw = torch.tanh(head.action(x))
    action = finish_action(raw, spec, bounds).reshape(-1, *shape)
    sigma = float(spec.head_params.get("exploration_sigma", 0.1))
    return PolicyOutput(action=action, mean=raw, log_std=torch.full_like(raw, float(np.log(sigma))))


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
