"""Which report episodes (``experiments/evaluate_runs.py`` labels) belong to a decision candidate;
one rule for E10's scripts (named apart from the other experiments' ``summarize.py``)."""

from __future__ import annotations


def candidate_label(name: str, doc: dict) -> str | None:
    """The evaluate_runs label of a decision candidate's name ("snapshot 3", "soft_vote", ...)."""
    if name.startswith("snapshot "):
        return f"member/{name.split()[1]}"
    if name == "weight average":
        return next((k for k in doc["mean"] if k.startswith("weight-average/")), None)
    return f"ensemble/{name}"
