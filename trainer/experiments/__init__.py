"""seerl experiment: grids of runs, locally or as Ray tasks, and their summaries."""
