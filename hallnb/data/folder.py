"""A data folder: rigs and their takes, the one interface between a rig and hallnb.

docs/data.md gives the layout; a lab's recordings and the simulator's takes are both such
folders (the simulator only adds ``take.json`` and the truth file beside each take)::

    DIR/<rig>/manipulator.json            the rig (segments, sensors, markers, rigid bodies)
    DIR/<rig>/train/<take>/serial.log     + motive.csv (+ take.json, manipulator.json)
    DIR/<rig>/test/<take>/serial.log      + motive.csv; <take> names the deformation mode

A take folder's own ``manipulator.json`` overrides the rig's. ``DIR`` may also be one rig
folder (it holds ``train/`` or ``test/``) or one take folder with its own
``manipulator.json`` (a rig of that one training take). The folder is only read.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from hallnb.errors import HallnbError, InputError
from hallnb.kernels.manipulator import Manipulator

#: Files every take folder holds; ``manipulator.json`` may be the rig's instead.
TAKE_FILES = ("serial.log", "motive.csv")
ROLES = ("train", "test")


@dataclass(frozen=True)
class Take:
    """One take folder of a rig.

    Attributes
    ----------
    name : str
        The folder's name (a test take's names its deformation mode).
    path : Path
        The folder.
    role : {"train", "test"}
        Where it sits in the rig's folder.
    manipulator_path : Path or None
        Its own ``manipulator.json`` if it has one, else the rig's, else ``None`` (a
        problem :func:`check_rigs` reports).
    """

    name: str
    path: Path
    role: str
    manipulator_path: Path | None

    @property
    def simulated(self) -> bool:
        """Whether the simulator wrote the take (its ``take.json`` says so).

        Returns
        -------
        bool
        """
        try:
            meta = json.loads((self.path / "take.json").read_text())
        except (OSError, ValueError):
            return False
        return isinstance(meta, dict) and meta.get("source") == "hallnb simulator"


@dataclass(frozen=True)
class Rig:
    """A rig's folder: its ``manipulator.json`` and its training and test takes.

    Attributes
    ----------
    name : str
        The folder's name, used in every output path and figure name.
    path : Path
        The folder.
    manipulator_path : Path or None
        ``<path>/manipulator.json`` if present.
    train, test : tuple of Take
        The take folders under ``train/`` and ``test/``, by name.
    """

    name: str
    path: Path
    manipulator_path: Path | None
    train: tuple[Take, ...]
    test: tuple[Take, ...]

    @property
    def takes(self) -> tuple[Take, ...]:
        """The training takes, then the test takes."""
        return self.train + self.test

    @cached_property
    def manipulator(self) -> Manipulator:
        """The rig's manipulator (its file, else its first take's).

        Returns
        -------
        Manipulator
        """
        path = self.manipulator_path or next(
            (t.manipulator_path for t in self.takes if t.manipulator_path), None
        )
        if path is None:
            raise InputError(f"{self.path}: no manipulator.json (docs/data.md)")
        return Manipulator.load(path)

    @property
    def simulated(self) -> bool:
        """Whether every take of the rig was written by the simulator.

        Returns
        -------
        bool
        """
        return bool(self.takes) and all(t.simulated for t in self.takes)

    def source(self, takes: tuple[Take, ...] | None = None) -> str:
        """Where numbers computed on ``takes`` (default: all) came from, in words.

        Parameters
        ----------
        takes : tuple of Take, optional

        Returns
        -------
        str
            E.g. ``"three-segment: simulated takes cs-y, combined"``.
        """
        takes = self.takes if takes is None else takes
        kinds = {t.simulated for t in takes}
        kind = "simulated" if kinds == {True} else "recorded" if kinds == {False} else "mixed"
        return f"{self.name}: {kind} takes {', '.join(t.name for t in takes)}"


def _holds_take(folder: Path) -> bool:
    return any((folder / f).exists() for f in TAKE_FILES)


def _subfolders(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_dir())


def _rig(folder: Path) -> Rig:
    man = folder / "manipulator.json"
    rig_man = man if man.is_file() else None
    groups = {}
    for role in ROLES:
        d = folder / role
        takes = []
        for t in _subfolders(d) if d.is_dir() else []:
            if t.name.startswith(".") and not _holds_take(t):
                continue  # .ipynb_checkpoints and the like
            own = t / "manipulator.json"
            takes.append(Take(t.name, t, role, own if own.is_file() else rig_man))
        groups[role] = tuple(takes)
    return Rig(folder.name, folder, rig_man, groups["train"], groups["test"])


def _layout_hint() -> str:
    return (
        "expected DIR/<rig>/manipulator.json with the takes in DIR/<rig>/train/<take>/ and "
        "DIR/<rig>/test/<take>/ (each with serial.log and motive.csv; docs/data.md)"
    )


def find_rigs(data_dir: str | Path) -> list[Rig]:
    """The rigs of a data folder (module docstring), by name.

    A folder of take folders without ``train/`` and ``test/`` is refused with an
    :class:`InputError` that says how to arrange it; nothing is guessed.

    Parameters
    ----------
    data_dir : str or Path
        A data folder, one rig folder, or one take folder with its ``manipulator.json``.

    Returns
    -------
    list of Rig
    """
    root = Path(data_dir)
    if not root.is_dir():
        raise InputError(f"--data {data_dir}: expected a data folder, it is not a directory")
    if any((root / r).is_dir() for r in ROLES):
        return [_rig(root)]
    if _holds_take(root):
        own = root / "manipulator.json"
        take = Take(root.name, root, "train", own if own.is_file() else None)
        return [Rig(root.name, root, take.manipulator_path, (take,), ())]
    rigs, loose = [], []
    for d in _subfolders(root):
        if any((d / r).is_dir() for r in ROLES):
            rigs.append(_rig(d))
        elif _holds_take(d) or any(_holds_take(s) for s in _subfolders(d)):
            loose.append(d)
    if loose:
        names = ", ".join(str(d) for d in loose[:5]) + (" ..." if len(loose) > 5 else "")
        raise InputError(
            f"--data {data_dir}: {names}: take folders without train/ or test/ around them; "
            f"{_layout_hint()}. Move each training take into <rig>/train/ and each test take "
            "into <rig>/test/"
        )
    if not rigs:
        raise InputError(f"--data {data_dir}: no rig folder in it; {_layout_hint()}")
    return rigs


def _take_problems(
    rig: Rig, take: Take, read_headers: bool
) -> tuple[list[str], Manipulator | None]:
    """The problems of one take folder, and its manipulator where it loads."""
    from hallnb.data.mocap import read_motive_assets

    problems = [
        f"{take.path}: no {f} (a take folder holds {', '.join(TAKE_FILES)})"
        for f in TAKE_FILES
        if not (take.path / f).is_file()
    ]
    if take.name.startswith("."):
        problems.append(
            f"{take.path}: a hidden take folder (its name starts with '.'); rename it to use it"
        )
    if not _utf8(take.name):  # its other problems would not print either
        return [f"{_shown(take.path)}: {_NOT_UTF8}"], None
    if take.manipulator_path is None:
        problems.append(f"{take.path}: no manipulator.json, neither in it nor in {rig.path}")
        return problems, None
    try:
        man = Manipulator.load(take.manipulator_path)
    except InputError as exc:
        return [*problems, str(exc)], None
    csv = take.path / "motive.csv"
    if not read_headers or not csv.is_file():
        return problems, man
    try:
        assets = read_motive_assets(csv)
    except HallnbError as exc:  # MocapFormatError, InputError
        return [*problems, str(exc)], man
    bodies = assets.get("Rigid Body", [])
    for body in [man.base_body] + ([man.tip_body] if man.tip_body else []):
        if body not in bodies:
            problems.append(
                f"{csv}: expected the rigid body {body!r} that {take.manipulator_path} names, "
                f"got rigid bodies {bodies}"
            )
    if man.markers is not None:
        have = set(assets.get("Marker", []))
        lack = [m for m in man.markers.names if m not in have]
        if lack:
            problems.append(
                f"{csv}: expected the markers {lack} that {take.manipulator_path} names, "
                f"got markers {sorted(have)}"
            )
    return problems, man


_NOT_UTF8 = "the folder's name is not valid UTF-8 (it names the output files and tables); rename it"


def _utf8(name: str) -> bool:
    """Whether a file name decoded by the file system (undecodable bytes as surrogates)
    is valid UTF-8."""
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _shown(path: Path) -> str:
    """A path for a message, undecodable bytes as ``\\xNN``."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def check_rigs(rigs: list[Rig], *, read_headers: bool = True) -> list[str]:
    """Every problem of a data folder's rigs that would stop the notebooks, one line each.

    Each names the folder and the file: a rig without training takes, a take without
    ``serial.log`` or ``motive.csv``, a hidden take folder that holds take files, a take
    without a ``manipulator.json`` (its own or the rig's), a ``manipulator.json`` that does
    not load, a take name used twice, takes of one rig with different segments or
    sensors, a rig or take folder whose name is not valid UTF-8 (its only problem named),
    and (``read_headers``) a ``motive.csv`` whose header does not read or that lacks a
    marker or rigid body the rig names. Every take is checked: one problem does not hide
    another.

    Parameters
    ----------
    rigs : list of Rig
        :func:`find_rigs`.
    read_headers : bool
        Also read each ``motive.csv``'s header.

    Returns
    -------
    list of str
        Empty when the folder is fine.
    """
    problems: list[str] = []
    for rig in rigs:
        if not _utf8(rig.name):  # its other problems would not print either
            problems.append(f"{_shown(rig.path)}: {_NOT_UTF8}")
            continue
        if not rig.train:
            problems.append(
                f"{rig.path / 'train'}: no training take (expected train/<take>/ with "
                "serial.log and motive.csv)"
            )
        names = [t.name for t in rig.takes]
        for dup in sorted({n for n in names if names.count(n) > 1}):
            problems.append(
                f"{rig.path}: take name {dup!r} is in train/ and test/; each take needs a "
                "name of its own (it names the output files)"
            )
        shapes: dict[tuple[int, int], str] = {}
        for take in rig.takes:
            found, man = _take_problems(rig, take, read_headers)
            problems += found
            if man is not None:
                shapes.setdefault((man.n_segments, len(man.sensor_s)), take.name)
        if len(shapes) > 1:
            problems.append(
                f"{rig.path}: takes of different rigs in one folder (segments, sensors: "
                f"{dict(shapes)}); one rig folder per manipulator"
            )
    return problems
