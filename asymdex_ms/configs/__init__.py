"""The configs the package ships: the paper's grids (``experiments/``) and the two-stage methods (``two_stage/``).

A ``--config`` takes a file path or the name of a packaged config (``table1_paper``, ``BottleCap-v1``), so an
installed package runs every command from any directory.
"""

from pathlib import Path

FOLDER = Path(__file__).resolve().parent
EXPERIMENTS = FOLDER / "experiments"
TWO_STAGE = FOLDER / "two_stage"


def resolve(config: str, folder: Path) -> Path:
    """``config`` as a file: an existing path, else the packaged ``folder/<config>.json``; a ``FileNotFoundError``
    naming the packaged ones otherwise."""
    path = Path(config)
    if path.is_file():
        return path
    packaged = folder / (path.name if path.suffix == ".json" else f"{path.name}.json")
    if path.parent == Path(".") and packaged.is_file():
        return packaged
    names = sorted(p.stem for p in folder.glob("*.json"))
    raise FileNotFoundError(f"{config}: no such file, nor a packaged config (packaged: {', '.join(names)})")
