"""Training: SEERL and its baselines (one record each), the loops that make a run's snapshots."""
