"""schemathesis' msgpack serializer for the server's ``application/msgpack`` bodies, registered once
on import (a global registry) and shared by every suite that fuzzes the OpenAPI schema."""

from __future__ import annotations

import msgpack
import schemathesis


def fit_msgpack(value):
    """Generated JSON values msgpack cannot hold (ints beyond 64 bits) become strings."""
    if isinstance(value, dict):
        return {k: fit_msgpack(v) for k, v in value.items()}
    if isinstance(value, list):
        return [fit_msgpack(v) for v in value]
    if isinstance(value, int) and not isinstance(value, bool) and not -(2**63) <= value < 2**64:
        return str(value)
    return value


@schemathesis.serializer("application/msgpack")
def _msgpack(ctx, value) -> bytes:
    return msgpack.packb(fit_msgpack(value), use_bin_type=True)
