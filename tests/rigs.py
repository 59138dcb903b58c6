"""Small simulated rigs in the data-folder layout (docs/data.md), for the tests.

The simulator writes a take folder with its own ``manipulator.json``, ``take.json`` and
``truth.npz``. A *simulated* rig keeps all three in each take and a copy of the manipulator
in the rig's folder (as :func:`hallnb.rig.sim.folder.write_data_folder` writes them); a
*recorded* one has the manipulator in the rig's folder only and neither ``take.json`` nor
the truth (as a lab's takes): the truth moves out of the data folder, into
``truth_dir/<rig>/<take>.npz``, or is removed.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import stat
from pathlib import Path

from hallnb.rig.sim import make_device, parse_faults, simulate_take, write_take


def make_rig(
    data_dir: Path,
    name: str,
    segments: int,
    takes: dict[str, tuple[str, str, float, int]],
    truth_dir: Path | None = None,
    *,
    simulated: bool = False,
    take_json: bool | None = None,
    faults: dict[str, str] | None = None,
    device_seed: int = 0,
    **device: object,
) -> Path:
    """Simulate the takes ``{folder name: (role, program, seconds, seed)}`` of one device
    into ``data_dir/<name>/<role>/<folder name>/``; returns the rig's folder.

    Parameters
    ----------
    simulated : bool
        Keep each take's ``manipulator.json``, ``take.json`` and ``truth.npz`` in place (a
        simulated rig); otherwise the manipulator moves to the rig's folder, the truth to
        ``truth_dir`` (or is removed) and ``take.json`` is removed (a recorded rig).
    take_json : bool, optional
        Keep each take's ``take.json`` (default: only in a simulated rig); a recorded rig
        that keeps it reads as simulated takes whose truth is elsewhere.
    faults : dict, optional
        Take name -> serial faults (:func:`hallnb.rig.sim.parse_faults`).
    device_seed, **device
        The device: :func:`hallnb.rig.sim.make_device`'s seed and
        :class:`hallnb.rig.sim.device.DeviceParams` overrides (``marker_layout``,
        ``clock_drift_ppm``, ``body_pivot_max``, ...).
    """
    rig = Path(data_dir) / name
    dev = make_device(segments, device_seed, **device)
    for take, (role, program, seconds, seed) in takes.items():
        folder = rig / role / take
        fault = parse_faults(faults[take]) if faults and take in faults else None
        write_take(simulate_take(dev, program, seconds, seed, fault), folder)
        if simulated:  # as write_data_folder: the take keeps its own, the rig has one too
            shutil.copy(folder / "manipulator.json", rig / "manipulator.json")
            continue
        shutil.move(folder / "manipulator.json", rig / "manipulator.json")
        if not take_json:
            (folder / "take.json").unlink()
        truth = folder / "truth.npz"
        if truth_dir is not None:
            (truth_dir / name).mkdir(parents=True, exist_ok=True)
            shutil.move(truth, truth_dir / name / f"{take}.npz")
        else:
            truth.unlink()
    return rig


def snapshot(folder: Path) -> dict[str, str]:
    """Relative path -> SHA-256 of every file under ``folder`` (and its folders as ``/``)."""
    out = {}
    for p in sorted(Path(folder).rglob("*")):
        rel = str(p.relative_to(folder))
        out[rel] = "/" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def make_read_only(folder: Path) -> None:
    """Take the write permission off ``folder`` and everything under it."""
    for root, _dirs, files in os.walk(folder):
        for f in files:
            p = Path(root) / f
            p.chmod(p.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    for root, dirs, _ in sorted(os.walk(folder), key=lambda x: -len(x[0])):
        for d in dirs:
            p = Path(root) / d
            p.chmod(p.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    Path(folder).chmod(Path(folder).stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


def make_writable(folder: Path) -> None:
    """Give the write permission back (so pytest can remove the folder)."""
    Path(folder).chmod(Path(folder).stat().st_mode | stat.S_IWUSR)
    for root, dirs, files in os.walk(folder):
        for n in dirs + files:
            p = Path(root) / n
            p.chmod(p.stat().st_mode | stat.S_IWUSR)


def copy_writable(src: Path, dst: Path) -> Path:
    """A copy of ``src`` (e.g. a read-only data folder) at ``dst`` that may be changed."""
    shutil.copytree(src, dst)
    make_writable(dst)
    return Path(dst)


def table_rig(
    root: Path,
    tables: dict,
    *,
    truths: dict | None = None,
    segments: int = 1,
    name: str = "rig",
):
    """A rig of hand-made processed tables, as notebook 03 leaves them.

    ``tables`` is ``{take: (role, table)}`` (tables of
    :func:`hallnb.data.takes.training_table`): each take gets a folder
    ``root/data/<name>/<role>/<take>/`` with empty ``serial.log`` and ``motive.csv`` and its
    table goes to ``root/out``'s processed folder, newer than the take's files (so
    :func:`hallnb.face.pipeline.rig_tables` reads it as current). ``truths`` ``{take: q
    (n, N, 3)}`` gives a take a ``truth.npz`` whose samples are the table's rows
    (``sensor_t_us`` its stamps, ``sensor_pcas`` and ``sensor_u`` the strains ``q``).

    Returns
    -------
    (Rig, Path)
        The rig and the results root ``root/out``.
    """
    import numpy as np

    from hallnb.data.folder import find_rigs
    from hallnb.face.pipeline import rig_outputs
    from hallnb.kernels.manipulator import Manipulator

    rig_dir = Path(root) / "data" / name
    for take, (role, _) in tables.items():
        folder = rig_dir / role / take
        folder.mkdir(parents=True)
        for f in ("serial.log", "motive.csv"):
            (folder / f).write_text("")
    for take, q in (truths or {}).items():
        t = tables[take][1]["t"].to_numpy(float)
        stamps = np.rint(t * 1e6).astype(np.int64)
        q = np.asarray(q, dtype=float)
        np.savez(rig_dir / tables[take][0] / take / "truth.npz", sensor_t_us=stamps,
                 sensor_pcas=q, sensor_u=q)  # fmt: skip
    lengths = (0.05,) if segments == 1 else (0.08,) * segments
    sensor_s = tuple(0.5 * lengths[0] + lengths[0] * i for i in range(segments))
    Manipulator(lengths, sensor_s).save(rig_dir / "manipulator.json")
    rig = find_rigs(rig_dir)[0]
    out = Path(root) / "out"
    processed = rig_outputs(rig, out).processed
    processed.mkdir(parents=True)
    for take, (_, table) in tables.items():
        table.to_parquet(processed / f"{take}.parquet", index=False)
    return rig, out
