"""Hyperparameters: RL Zoo's files read without eval, the project's presets, their resolution."""
