"""trainer.presets.literals: RL Zoo's Python-literal strings read without eval; everything else refused."""

from __future__ import annotations

import pytest

from trainer.presets.literals import parse_literal

NAMES = {"nn.ReLU": "relu", "th.nn.Tanh": "tanh"}


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("dict(net_arch=[400, 300], log_std_init=-3)", {"net_arch": [400, 300], "log_std_init": -3}),
        (
            "dict(activation_fn=nn.ReLU, net_arch=dict(pi=[256], vf=[256]))",
            {"activation_fn": "relu", "net_arch": {"pi": [256], "vf": [256]}},
        ),
        ("dict(\n   log_std_init=-2.7,\n   ortho_init=False,\n )", {"log_std_init": -2.7, "ortho_init": False}),
        ("{'norm_obs': True, 'norm_reward': False}", {"norm_obs": True, "norm_reward": False}),
        ("dict(a=None, b=(1, +2), c='x', d=th.nn.Tanh, e=1e-5)", {"a": None, "b": [1, 2], "c": "x", "d": "tanh", "e": 1e-5}),
    ],
)  # fmt: skip
def test_accepts_the_zoo_forms(text, expected):
    assert parse_literal(text, names=NAMES) == expected


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("dict(activation_fn=lambda x: x)", "unsupported expression 'lambda x: x' at column 20"),
        ("__import__('os').system('true')", "unsupported call \"__import__('os').system('true')\""),
        ("dict(a=nn.Mish)", "unknown name 'nn.Mish' at column 8"),
        ("dict(a=1 + 2)", "unsupported expression '1 + 2'"),
        ("dict(a=-x)", "unsupported expression '-x'"),
        ("dict(**other)", "unsupported unpacking of 'other'"),
        ("dict([('a', 1)])", "unsupported call"),
        ("{1: 2}", "unsupported (non-string) key '1'"),
        ("b'raw'", "unsupported expression \"b'raw'\""),
        ("[x for x in y]", "unsupported expression"),
        ("dict(", "is not a Python literal"),
    ],
)
def test_refuses_everything_else_naming_it(text, message):
    with pytest.raises(ValueError, match=r"^policy_kwargs: ") as exc:
        parse_literal(text, names=NAMES, what="policy_kwargs")
    assert message in str(exc.value)


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(ValueError, match=r"known names: \['nn.ReLU', 'th.nn.Tanh'\]"):
        parse_literal("dict(activation_fn=nn.SiLU)", names=NAMES)
