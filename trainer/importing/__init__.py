"""seerl import: SB3 models trained elsewhere, read, checked and rolled out into a run."""
