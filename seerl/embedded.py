"""The small real bundles shipped inside the package (``seerl serve`` with no bundle uses one).

They are trained by ``scripts/make_embedded_bundles.py`` with the project's own trainer.
"""

from __future__ import annotations

from pathlib import Path

EMBEDDED_DIR = Path(__file__).parent / "bundles"
DEFAULT_BUNDLE = "pendulum-sac"


def embedded_bundles() -> dict[str, Path]:
    """Name -> path of every embedded bundle (a directory holding a manifest.json)."""
    if not EMBEDDED_DIR.is_dir():
        return {}
    return {p.name: p for p in sorted(EMBEDDED_DIR.iterdir()) if (p / "manifest.json").is_file()}


def embedded_bundle(name: str = DEFAULT_BUNDLE) -> Path:
    """Path of the embedded bundle ``name``; a clear error names the ones that exist."""
    bundles = embedded_bundles()
    if name not in bundles:
        raise FileNotFoundError(
            f"no embedded bundle {name!r}; shipped: {sorted(bundles) or 'none'} "
            "(regenerate them with scripts/make_embedded_bundles.py)"
        )
    return bundles[name]


def bundle_argument(given: str, command: str) -> Path:
    """The bundle a command line's BUNDLE means: a path (a run directory means its bundle, said on
    stderr), else the name of an embedded bundle."""
    import sys

    from seerl.bundle import bundle_dir_of

    path = Path(given)
    if not path.exists() and given in embedded_bundles():
        return embedded_bundles()[given]
    if not path.exists():
        raise FileNotFoundError(
            f"BUNDLE {given} does not exist (a bundle directory, a run directory holding one, "
            f"or an embedded bundle: {sorted(embedded_bundles())})"
        )
    path, note = bundle_dir_of(path)
    if note:
        print(f"seerl {command}: {note}", file=sys.stderr)
    return path
