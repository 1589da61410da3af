"""Python-literal strings of RL Zoo's hyperparameter files, read without ``eval``.

RL Zoo writes some settings as Python source (``policy_kwargs: "dict(net_arch=[400, 300],
activation_fn=nn.ReLU)"``, ``normalize: "{'norm_obs': True, 'norm_reward': False}"``) and
``eval``s them. Here the string is parsed with :func:`ast.parse` and only a whitelist of node types
is turned into a value: ``dict(...)`` calls with keyword arguments, ``{...}`` with string keys,
lists and tuples (both become lists, the JSON form), numbers (also negative), strings,
``True``/``False``/``None``, and dotted names found in an explicit table (``nn.ReLU`` ->
``"relu"``). Anything else is refused with a message that names the expression and where it is.
"""

from __future__ import annotations

import ast
from collections.abc import Mapping
from typing import Any


def parse_literal(text: str, *, names: Mapping[str, Any] | None = None, what: str = "value") -> Any:
    """The JSON value of the Python literal ``text``; a ValueError naming what is refused.

    ``names``: dotted name -> value (``{"nn.ReLU": "relu"}``); any other name is refused.
    ``what`` prefixes every message (``"policy_kwargs"``).
    """
    source = " ".join(str(text).split())  # YAML folds lines; newlines/indents carry no meaning
    try:
        tree = ast.parse(source, mode="eval")
    except SyntaxError as exc:
        raise ValueError(f"{what}: {source!r} is not a Python literal ({exc.msg})") from None
    return _Reader(source, names or {}, what).value(tree.body)


def dotted_name(node: ast.expr) -> str | None:
    """``nn.ReLU`` -> "nn.ReLU"; None when ``node`` is not a plain (dotted) name."""
    parts: list[str] = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    parts.append(node.id)
    return ".".join(reversed(parts))


class _Reader:
    def __init__(self, source: str, names: Mapping[str, Any], what: str) -> None:
        self.source = source
        self.names = names
        self.what = what

    def refuse(
        self, node: ast.expr, reason: str = "unsupported expression", hint: str = ""
    ) -> ValueError:
        segment = ast.get_source_segment(self.source, node) or type(node).__name__
        return ValueError(
            f"{self.what}: {reason} {segment!r} at column {node.col_offset + 1} of "
            f"{self.source!r}{hint}"
        )

    def value(self, node: ast.expr) -> Any:
        if isinstance(node, ast.Constant):
            if node.value is None or isinstance(node.value, (bool, int, float, str)):
                return node.value
            raise self.refuse(node)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            operand = node.operand
            if (
                isinstance(operand, ast.Constant)
                and isinstance(operand.value, (int, float))
                and not isinstance(operand.value, bool)
            ):
                return -operand.value if isinstance(node.op, ast.USub) else operand.value
            raise self.refuse(node)
        if isinstance(node, (ast.List, ast.Tuple)):
            return [self.value(item) for item in node.elts]
        if isinstance(node, ast.Dict):
            out = {}
            for key, item in zip(node.keys, node.values, strict=True):
                if key is None:  # {**other}
                    raise self.refuse(item, "unsupported unpacking of")
                if not (isinstance(key, ast.Constant) and isinstance(key.value, str)):
                    raise self.refuse(key, "unsupported (non-string) key")
                out[key.value] = self.value(item)
            return out
        if isinstance(node, ast.Call):
            return self.call(node)
        name = dotted_name(node)
        if name is not None:
            if name not in self.names:
                raise self.refuse(node, "unknown name", f"; known names: {sorted(self.names)}")
            return self.names[name]
        raise self.refuse(node)

    def call(self, node: ast.Call) -> dict:
        # dict(key=value, ...) is the only call: RL Zoo writes its keyword tables that way.
        if dotted_name(node.func) != "dict" or node.args:
            raise self.refuse(node, "unsupported call")
        out = {}
        for keyword in node.keywords:
            if keyword.arg is None:  # dict(**other)
                raise self.refuse(keyword.value, "unsupported unpacking of")
            out[keyword.arg] = self.value(keyword.value)
        return out
