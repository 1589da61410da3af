"""The trainer's command lines: seerl train, presets, select, import and experiment (argparse only
here; each command's work is in its room)."""
