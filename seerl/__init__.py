"""SEERL core: bundle format, ensemble strategies, policy networks, the stacked ensemble.

The core imports torch, numpy and safetensors only; ``trainer``, ``server`` and ``clients`` build on
it (docs/architecture.md).
"""

__version__ = "0.1.0"
