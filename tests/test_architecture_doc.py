"""docs/architecture.md's module index is generated from the modules and lists every one."""

from __future__ import annotations

from pathlib import Path

from tests.scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


def _module():
    return load_script("scripts/module_index.py", "module_index")


def test_module_index_is_current():
    module = _module()
    text = (ROOT / "docs/architecture.md").read_text(encoding="utf-8")
    assert module.render(text) == text, "stale: run .venv/bin/python scripts/module_index.py"


def test_every_module_of_the_packages_has_a_row():
    module = _module()
    text = (ROOT / "docs/architecture.md").read_text(encoding="utf-8")
    on_disk = {str(p.relative_to(ROOT)) for p in module.modules()}
    assert len(on_disk) > 100
    for path in on_disk:
        assert f"| `{path}` |" in text, path
