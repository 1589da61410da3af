"""The packages' imports run one way and form no loop, counting every import statement: module
level, inside functions, and under ``TYPE_CHECKING``.

Which package may import which is written once, in ``MAY_IMPORT`` (docs/architecture.md, "Parts
and the direction of imports"), and which room of the trainer may import which, in
``TRAINER_ROOMS``; inside a room, modules may import each other only without a loop.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAY_IMPORT = {
    "seerl": set(),  # the core; seerl/cli.py names the others' modules by string only
    "trainer": {"seerl"},
    "server": {"seerl"},
    "clients": {"seerl"},
}


# The trainer's rooms, each with the rooms it may import ("trainer": the modules at its top,
# which every room shares). Lower rooms never import higher ones.
_FLOOR = "trainer"
TRAINER_ROOMS = {
    _FLOOR: set(),
    "trainer.learners": {_FLOOR},
    "trainer.presets": {_FLOOR, "trainer.learners"},
    "trainer.snapshots": {_FLOOR, "trainer.learners"},
    "trainer.training": {_FLOOR, "trainer.learners", "trainer.presets", "trainer.snapshots"},
    "trainer.selection": {_FLOOR, "trainer.learners", "trainer.snapshots", "trainer.training"},
    "trainer.importing": {
        _FLOOR, "trainer.learners", "trainer.presets", "trainer.snapshots", "trainer.training",
        "trainer.selection",
    },
    "trainer.experiments": {
        _FLOOR, "trainer.learners", "trainer.presets", "trainer.snapshots", "trainer.training",
        "trainer.selection",
    },
    "trainer.cli": set(),  # filled below: every other room
}  # fmt: skip
TRAINER_ROOMS["trainer.cli"] = set(TRAINER_ROOMS) - {"trainer.cli"}


def trainer_room(module: str) -> str | None:
    """The room of a trainer module (None outside the trainer)."""
    if module.split(".")[0] != "trainer":
        return None
    rooms = [
        r for r in TRAINER_ROOMS if r != _FLOOR and (module == r or module.startswith(r + "."))
    ]
    return rooms[0] if rooms else _FLOOR


def modules() -> dict[str, Path]:
    found = {}
    for package in MAY_IMPORT:
        for path in (ROOT / package).rglob("*.py"):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            found[name.removesuffix(".__init__")] = path
    return found


def import_graph() -> dict[str, set[str]]:
    """module -> the project's modules it imports (a name imported from a package counts as the
    submodule when there is one, else the package)."""
    mods = modules()

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*parts, base] if base else parts)
                targets = [f"{base}.{alias.name}" for alias in node.names]
            else:
                continue
            for target in targets:
                found = resolve(target)
                if found is not None and found != name:
                    graph[name].add(found)
    return graph


def loops(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_loops():
    graph = import_graph()
    assert len(graph) > 100
    assert loops(graph) == []


def test_packages_import_in_the_allowed_direction():
    wrong = sorted(
        f"{module} imports {target}"
        for module, targets in import_graph().items()
        for target in targets
        if target.split(".")[0] != module.split(".")[0]
        and target.split(".")[0] not in MAY_IMPORT[module.split(".")[0]]
    )
    assert wrong == []


def room_violations(graph: dict[str, set[str]]) -> list[str]:
    """Imports from one trainer room into a room it may not import."""
    wrong = []
    for module, targets in graph.items():
        here = trainer_room(module)
        for target in targets:
            there = trainer_room(target)
            inside = here is not None and there is not None and there != here
            if inside and there not in TRAINER_ROOMS[here]:  # type: ignore[index]
                wrong.append(f"{module} ({here}) imports {target} ({there})")
    return sorted(wrong)


def test_the_trainers_rooms_import_in_the_allowed_direction():
    graph = import_graph()
    rooms = {trainer_room(m) for m in graph} - {None}
    assert rooms == set(TRAINER_ROOMS)  # every room holds modules
    assert room_violations(graph) == []


def test_the_room_check_finds_an_import_upwards():
    planted = {"trainer.learners.sb3": {"trainer.training.train", "trainer.config"}}
    assert room_violations(planted) == [
        "trainer.learners.sb3 (trainer.learners) imports trainer.training.train (trainer.training)"
    ]


def test_the_loop_finder_finds_a_loop():
    assert loops({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
