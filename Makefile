# Two entry points, both safe on a fresh machine (they create .venv on first use).
#   make serve   set up, then serve the embedded default bundle on 127.0.0.1:8000
#   make test    set up, then run the test suite
PY := .venv/bin/python

.venv/.installed: pyproject.toml scripts/setup.sh
	bash scripts/setup.sh

.PHONY: setup serve test lint bench
setup: .venv/.installed

serve: .venv/.installed
	.venv/bin/seerl serve

test: .venv/.installed
	$(PY) -m pytest

# mypy reads its configuration (the packages, per-module overrides) from pyproject.toml
lint: .venv/.installed
	.venv/bin/ruff check . && .venv/bin/ruff format --check . && .venv/bin/mypy
