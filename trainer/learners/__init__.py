"""The base learners: one record each, their registry, exporters and selection formulas."""
