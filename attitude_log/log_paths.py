"""Where a log is: a bag folder, the run folder around it, or one MCAP file alone
(``resolve_log``), and the log library's one error type (``LogError``)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from attitude_log.reader import bag_files, read_metadata
from attitude_log.schema import (
    METADATA_FILE,
    BagError,
)

#: the log library's one error type: a log cannot be written or read as asked; the message
#: names the path and the reason. The same class as ``schema.BagError`` (the writer's and
#: ``reader.read_bag``'s name for it), so one ``except`` covers every read path.
LogError = BagError


@dataclass(frozen=True)
class LogPaths:
    """Where a log lives and which MCAP files it is.

    ``file`` is None for a bag: a bag folder (metadata.yaml + MCAP, or a cut-off one with
    MCAP only), also when it was named by its one MCAP file. ``file`` is set when one MCAP
    file was named that is not a whole bag described by metadata.yaml (a file on its own, or
    one of several): then that file, and only it, is the log, read from its own MCAP
    summary. ``bag_dir`` is the folder holding the log; ``run_dir`` the run folder around
    it, when the log is that run's recording."""

    bag_dir: Path
    run_dir: Path | None
    file: Path | None = None

    @property
    def where(self) -> Path:
        """The path that names this log in messages: the file, else the bag folder."""
        return self.file if self.file is not None else self.bag_dir

    @property
    def has_metadata(self) -> bool:
        """True when metadata.yaml describes this log (a bag folder that has one)."""
        return self.file is None and (self.bag_dir / METADATA_FILE).is_file()

    def files(self) -> list[Path]:
        """The MCAP files of a finished log, in recording order: the named file, or those
        metadata.yaml lists. LogError when a bag's metadata.yaml cannot be used."""
        if self.file is not None:
            return [self.file]
        try:
            return bag_files(self.bag_dir)
        except BagError as exc:
            raise LogError(str(exc)) from None

    @property
    def mcap_files(self) -> list[Path]:
        """The MCAP files to scan or salvage: the named file; for a bag folder, those its
        metadata.yaml lists when it can be read, else every ``*.mcap`` in the folder (a
        recording cut off before writing metadata.yaml)."""
        if self.file is not None:
            return [self.file]
        try:
            return bag_files(self.bag_dir)
        except BagError:
            return sorted(self.bag_dir.glob("*.mcap"))

    @property
    def in_bag_folder(self) -> bool:
        """True when the folder holding the log is a bag folder (the log's own, one with a
        metadata.yaml, or a run's): outputs never go into it."""
        return self.file is None or (self.bag_dir / METADATA_FILE).is_file() \
            or self.run_dir is not None or _run_of(self.bag_dir) is not None

    def inside_input(self, out: str | os.PathLike[str]) -> bool:
        """True when writing to ``out`` would write into the input: the named file, or into
        a bag folder holding the log."""
        out = Path(out).absolute()
        if self.file is not None and out == self.file:
            return True
        return self.in_bag_folder and (out == self.bag_dir or self.bag_dir in out.parents)

    def default_output(self, kind: str) -> Path:
        """Where an output ``kind`` ("report", "resim", "recovered") goes by default. A bag:
        ``<run>/<kind>`` (or ``<kind>`` beside the bag folder), ``<bag>_recovered``. A single
        file: ``<run>/<kind>`` when it is part of a run's bag, else ``<stem>_<kind>`` beside
        the file, or beside its folder when that is a bag folder; ``<stem>_recovered``."""
        if self.file is None:
            if kind == "recovered":
                return self.bag_dir.with_name(f"{self.bag_dir.name}_recovered")
            return (self.run_dir or self.bag_dir.parent) / kind
        if self.run_dir is not None and kind != "recovered":
            return self.run_dir / kind
        home = self.bag_dir.parent if self.in_bag_folder else self.bag_dir
        return home / f"{self.file.stem}_{kind}"


def _listed_files(folder: Path) -> list[str] | None:
    """The file names metadata.yaml of ``folder`` lists, or None when it has none or it
    cannot be read (then it describes nothing)."""
    try:
        info = read_metadata(folder)
    except BagError:
        return None
    return [Path(str(f)).name for f in info.get("relative_file_paths") or []]


def _run_of(bag_dir: Path) -> Path | None:
    return bag_dir.parent.absolute() if (bag_dir.parent / "config.yaml").is_file() else None


def resolve_log(path: str | os.PathLike[str] | LogPaths) -> LogPaths:
    """What ``path`` names (a ``LogPaths`` is returned as it is):

    - a bag folder, or a run folder with ``bag/``: that bag (the files its metadata.yaml
      lists; without metadata.yaml, a cut-off recording: every ``*.mcap`` in it);
    - an ``.mcap`` file: exactly that file. When it is the one file the folder's
      metadata.yaml lists, it is that bag (same as naming the folder); otherwise (no
      metadata.yaml, an unreadable one, or one listing other or more files) the file alone,
      from its own summary. It belongs to the run around the folder only when it is part of
      that run's bag (listed in metadata.yaml, or the only MCAP of a folder without one).

    LogError naming the path when there is no log there."""
    if isinstance(path, LogPaths):
        return path
    p = Path(path).expanduser()
    if not p.exists():
        raise LogError(f"no log at {p}: it does not exist")
    if p.is_file():
        if p.suffix != ".mcap":
            raise LogError(f"{p} is not a log (expected a bag folder, a run folder or an "
                           ".mcap file)")
        folder = p.parent.absolute()
        listed = _listed_files(folder)
        if listed == [p.name]:
            return LogPaths(folder, _run_of(folder))
        if listed is not None:
            in_bag = p.name in listed
        else:
            in_bag = not (folder / METADATA_FILE).exists() and [
                f.name for f in folder.glob("*.mcap")] == [p.name]
        return LogPaths(folder, _run_of(folder) if in_bag else None, p.absolute())
    if not (p / METADATA_FILE).is_file() and not any(p.glob("*.mcap")) \
            and (p / "bag").is_dir():
        p = p / "bag"
    if not (p / METADATA_FILE).is_file() and not any(p.glob("*.mcap")):
        raise LogError(f"no log in {p}: no {METADATA_FILE}, no .mcap file and no bag/ "
                       "folder")
    return LogPaths(p.absolute(), _run_of(p))


def read_yaml(path: Path) -> Any:
    """A YAML file's content; LogError naming it when it cannot be read."""
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as exc:
        raise LogError(f"cannot read {path}: {exc}") from None
