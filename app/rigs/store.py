"""Where rigs come from: the ones softarm ships (app/rigs/shipped) and a lab's own, in the data
directory's `rigs/`; a rig is named by its name or given as a file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from app.docfile import DocKind, read_file
from app.rigs.model import Rig, parse_rig

SHIPPED_DIR = Path(__file__).resolve().parent / "shipped"
RIGS_DIRNAME = "rigs"
SUFFIXES = (".yaml", ".yml", ".json")
DEFAULT_RIG = "testbed"
RIG_FILE = DocKind(max_bytes=200_000, too_big="a rig description is a short file",
                   shape="a rig is a mapping with name and joints")  # fmt: skip


@dataclass(frozen=True)
class RigEntry:
    """A rig as `softarm rigs` lists it: where it is from, and what is wrong with it if anything."""

    name: str
    source: str  # "shipped" or "lab"
    path: Path
    rig: Rig | None
    error: str | None = None


def load_rig_file(path: str | Path) -> Rig:
    """A rig from a YAML or JSON file; ValueError naming the file and the field."""
    return parse_rig(read_file(path, RIG_FILE), str(path))


def _files(directory: Path) -> list[Path]:
    if not directory.is_dir():
        return []
    return sorted(p for p in directory.iterdir() if p.suffix.lower() in SUFFIXES and p.is_file())


def _shipped() -> list[Path]:
    """The shipped rigs' files, the default first."""
    return sorted(_files(SHIPPED_DIR), key=lambda p: (p.stem != DEFAULT_RIG, p.stem))


def list_rigs(data_root: Path | None) -> list[RigEntry]:
    """Every rig: the shipped ones, then the lab's (each file read; a bad one listed with its error)."""
    out = [RigEntry(p.stem, "shipped", p, load_rig_file(p)) for p in _shipped()]
    taken = {e.name for e in out}
    for p in _files(data_root / RIGS_DIRNAME) if data_root is not None else []:
        try:
            rig = load_rig_file(p)
        except ValueError as exc:
            out.append(RigEntry(p.stem, "lab", p, None, str(exc)))
            continue
        if rig.name in taken:
            out.append(RigEntry(rig.name, "lab", p, None, f"{p}: {rig.name!r} is already a rig's name; rename it"))
            continue
        if rig.name != p.stem:
            out.append(RigEntry(rig.name, "lab", p, None, f"{p}: the file names {p.stem!r}, the rig {rig.name!r}; "
                                                          "name the file after the rig"))  # fmt: skip
            continue
        taken.add(rig.name)
        out.append(RigEntry(rig.name, "lab", p, rig))
    return out


def is_shipped(name: str) -> bool:
    """Whether `name` is a rig softarm ships (read without the data directory)."""
    return any(p.stem == name for p in _shipped())


def is_rig_file(given: str) -> bool:
    """Whether --rig names a file (a path, or a rig file's suffix) rather than a rig by name."""
    return Path(given).suffix.lower() in SUFFIXES or "/" in given


def load_rig(given: str | None, data_root: Path | None, field: str = "--rig") -> Rig:
    """--rig NAME|FILE (None: the testbed): a file if it names one, else a rig by name; ValueError
    naming `field` and the rigs there are."""
    if given is None:
        given = DEFAULT_RIG
    if is_rig_file(given):
        try:
            return load_rig_file(Path(given).expanduser())
        except ValueError as exc:
            raise ValueError(f"{field}: {exc}") from None
    entries = list_rigs(data_root)
    # A good rig by the name, before any broken or clashing file that claims it.
    entry = next((e for e in entries if e.name == given and e.rig is not None), None) or next(
        (e for e in entries if e.name == given), None
    )
    if entry is None:
        names = ", ".join(dict.fromkeys(e.name for e in entries))
        raise ValueError(f"{field}: no rig {given!r}; the rigs: {names} (or give a rig file)")
    if entry.rig is None:
        raise ValueError(f"{field}: {entry.error}")
    return entry.rig
