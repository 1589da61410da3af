"""The run directory's snapshots, written atomically and read back, and their measured returns."""
