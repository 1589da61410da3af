"""The paper's base learners that Stable-Baselines3 lacks, with SB3's algorithm interface:
Rainbow DQN (Hessel et al. 2018), ACER (Wang et al. 2017) and ACKTR (Wu et al. 2017).

Their records (``trainer.learners.record.Learner``: exporter, selection formula, presets) are in
``trainer.learners.algos.learners``; exporters in ``trainer.learners.algos.export``, formulas in
``trainer.learners.algos.evaluate``.
"""

from __future__ import annotations

import importlib
from typing import Any

from trainer.learners.algos.acer import ACER
from trainer.learners.algos.acktr import ACKTR
from trainer.learners.algos.rainbow import Rainbow

# Read on first use (PEP 562): importing the package loads the algorithms only.
_LAZY = {
    "export_rainbow": "export",
    "export_acer": "export",
    "export_acktr": "export",
    "EXTRA_PRESETS": "learners",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"trainer.learners.algos.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ACER",
    "ACKTR",
    "EXTRA_PRESETS",
    "Rainbow",
    "export_acer",
    "export_acktr",
    "export_rainbow",
]
