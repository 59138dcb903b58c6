"""The paper's two rigs, simulated into a data folder like a lab's (docs/data.md).

A lab's recordings and the simulator's takes reach the rest of hallnb the same way: a data
folder, a sub-folder per rig with its ``manipulator.json`` and its takes under ``train/``
and ``test/``. :func:`write_data_folder` writes the paper's one-segment rig (Sec. III-B)
and three-segment rig (Sec. IV) so; each take holds what a rig's does (``serial.log``,
``motive.csv``) plus ``take.json`` and the truth (``truth.npz``), which only the
evaluation reads::

    <root>/one-segment/manipulator.json
    <root>/one-segment/train/random/        300 s of random tendon actuation (60 s quick)
    <root>/one-segment/test/twist-circle/   Fig. 6
    <root>/one-segment/test/rate/           Fig. 7: one bending at five speeds
    <root>/one-segment/test/rotate/         the undeformed rod turned: the Earth's field
    <root>/three-segment/...                1500 s (150 s quick); the five Table III modes

Every rig is one simulated device (``device_seed``); each take has its own seed
(:func:`take_seed`), so the takes of a seed are those of the earlier per-take pipeline.
"""

from __future__ import annotations

import json
from pathlib import Path

from hallnb.errors import InputError
from hallnb.kernels.manipulator import Manipulator
from hallnb.rig.sim.device import make_device
from hallnb.rig.sim.files import write_take
from hallnb.rig.sim.programs import default_seconds
from hallnb.rig.sim.take import simulate_take

#: The rig folders of the paper's manipulators, by number of segments.
RIG_NAMES = {1: "one-segment", 3: "three-segment"}
#: The test takes of each rig: the paper's programs (Sec. III-B, IV-B, Table III), the
#: strain-rate program (Fig. 7) and the Earth-field program (Sec. III-A).
TEST_PROGRAMS: dict[int, tuple[str, ...]] = {
    1: ("twist-circle", "rate", "rotate"),
    3: ("cs-y", "cs-yz", "c-torsion", "s-torsion", "combined", "rotate"),
}
#: The name of each rig's training take (random tendon actuation).
TRAIN_TAKE = "random"
#: Programs simulated at their natural length also in a quick folder.
FULL_LENGTH = ("rate", "rotate")


def take_seed(seed: int, program: str) -> int:
    """The take seed of ``program`` in a run with root ``seed``: the training take uses the
    seed itself, each test program its own offset (so their noise never repeats).

    Parameters
    ----------
    seed : int
        The run's root seed.
    program : str
        ``"train"`` or a test program.

    Returns
    -------
    int
    """
    offsets = {"train": 0, "rate": 201, "rotate": 202}
    for k, p in enumerate(TEST_PROGRAMS[3][:5]):
        offsets[p] = 101 + k
    offsets["twist-circle"] = 101
    return 1000 * int(seed) + offsets.get(program, 300)


def take_seconds(program: str, segments: int, quick: bool) -> float:
    """The length of a take (s): the paper's 5 and 25 minutes of training (60 s and 150 s
    quick), each test program at its natural length (its first 40 s quick; the ``rate``
    and ``rotate`` programs always whole).

    Parameters
    ----------
    program : str
        ``"train"`` or a test program.
    segments : int
        1 or 3.
    quick : bool
        The small sizes.

    Returns
    -------
    float
    """
    if program == "train":
        return (60.0 if segments == 1 else 150.0) if quick else default_seconds("train", segments)
    natural = default_seconds(program, segments)
    return min(40.0, natural) if quick and program not in FULL_LENGTH else natural


def _is_current(folder: Path, want: dict, manipulator: Manipulator) -> bool:
    """Whether a take folder on disk is the one asked for (program, length, seeds, rig)."""
    if not all((folder / f).is_file() for f in ("serial.log", "motive.csv", "truth.npz")):
        return False
    try:
        meta = json.loads((folder / "take.json").read_text())
        same_rig = Manipulator.load(folder / "manipulator.json") == manipulator
    except (OSError, ValueError, InputError):
        return False
    return same_rig and all(meta.get(k) == v for k, v in want.items())


def write_data_folder(
    root: str | Path,
    *,
    quick: bool = True,
    seed: int = 0,
    device_seed: int = 0,
    segments: tuple[int, ...] = (1, 3),
    progress: bool = True,
) -> Path:
    """Simulate the paper's rigs into a data folder (module docstring), reusing takes
    already there.

    A take folder on disk is kept when its ``take.json`` has the asked program, length
    and seeds and its ``manipulator.json`` is the simulator's rig as it is now; any other
    is simulated again. Prints each take it simulates.

    Parameters
    ----------
    root : str or Path
        The data folder to write (made if missing).
    quick : bool
        The small sizes (:func:`take_seconds`).
    seed : int
        The run's root seed (:func:`take_seed`).
    device_seed : int
        The simulated device of both rigs (its fabrication errors, clock, clamp).
    segments : tuple of int
        Which rigs: 1 and/or 3 segments.
    progress : bool
        Progress bars while simulating.

    Returns
    -------
    Path
        ``root``.
    """
    root = Path(root)
    for n in segments:
        if n not in RIG_NAMES:
            raise InputError(f"segments: expected 1 and/or 3, got {n!r}")
        device = make_device(n, device_seed)
        rig = root / RIG_NAMES[n]
        rig.mkdir(parents=True, exist_ok=True)
        device.manipulator.save(rig / "manipulator.json")
        for program in ("train", *TEST_PROGRAMS[n]):
            name = TRAIN_TAKE if program == "train" else program
            folder = rig / ("train" if program == "train" else "test") / name
            seconds, tseed = take_seconds(program, n, quick), take_seed(seed, program)
            want = {
                "program": program,
                "seconds": seconds,
                "seed": tseed,
                "device_seed": device_seed,
            }
            if _is_current(folder, want, device.manipulator):
                continue
            print(f"simulating {RIG_NAMES[n]}/{folder.parent.name}/{name} ({seconds:g} s)")
            write_take(simulate_take(device, program, seconds, tseed, progress=progress), folder)
    return root
