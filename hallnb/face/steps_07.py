"""Notebook 07's steps: the rig file and the strain network behind a port.

- :func:`rig_for` -- the rod: ``manipulator.json``, or the simulated device's behind a
  ``hallsim://`` port;
- :func:`live_model` -- the strain networks: the user's file, notebook 04's, or (on the
  simulated board, where neither is found) a small one trained here at the quick size on
  a short simulated take, saying which.

The notebook then reads the port in the background, every frame estimated
(:class:`hallnb.shape.live.LiveStream`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hallnb.errors import InputError


def _hallsim(port: str) -> dict | None:
    if not port.startswith("hallsim://"):
        return None
    from hallnb.rig.board.protocol_hallsim import parse_url

    return parse_url(port)


def rig_for(port: str, manipulator_file: str | Path | None = None) -> Any:
    """The rod behind ``port``.

    Parameters
    ----------
    port : str
        Device path or pyserial URL.
    manipulator_file : str or Path, optional
        The rig's ``manipulator.json``; needed unless the port is ``hallsim://``.

    Returns
    -------
    hallnb.kernels.manipulator.Manipulator
    """
    from hallnb.kernels.manipulator import Manipulator

    if manipulator_file is not None:
        return Manipulator.load(manipulator_file)
    o = _hallsim(port)
    if o is None:
        raise InputError(
            f"manipulator_file: needed for {port} (the rig's manipulator.json, docs/data.md)"
        )
    from hallnb.rig.sim import make_device

    return make_device(o["segments"], o["device_seed"]).manipulator


@dataclass(frozen=True)
class LiveModel:
    """The strain networks of a live session and where they came from.

    Attributes
    ----------
    model : StrainNetSet or StrainNet
        One network per sensor.
    path : Path
        Its file.
    note : str
        Where it came from, in a sentence.
    """

    model: Any
    path: Path
    note: str


def live_model(
    port: str,
    model_file: str | Path | None = None,
    *,
    seed: int = 0,
    quick: bool = True,
    out_dir: str | Path | None = None,
) -> LiveModel:
    """The strain networks for ``port``: ``model_file``, else notebook 04's for the
    simulated device, else trained here (quick size, a short simulated take).

    Parameters
    ----------
    port : str
        Device path or pyserial URL.
    model_file : str or Path, optional
        A strain-network file (docs/strainnet.md); needed unless the port is ``hallsim://``.
    seed : int
        The run's seed (which of notebook 04's networks).
    quick : bool
        The size to train at when none is found.
    out_dir : str or Path, optional
        The results root (its ``data/models/``).

    Returns
    -------
    LiveModel
    """
    from hallnb.learn.strainnet import read_strainnet

    if model_file is not None:
        path = Path(model_file)
        if not path.is_file():
            raise InputError(f"model_file {path}: no such file (a strain-network .npz)")
        return LiveModel(read_strainnet(path), path, f"the networks of {path}")
    o = _hallsim(port)
    if o is None:
        raise InputError(
            f"model_file: needed for {port} (the strain networks of this rig, from notebook "
            "04 on its takes, docs/strainnet.md)"
        )
    import dataclasses

    from hallnb.data.folder import find_rigs
    from hallnb.face import pipeline
    from hallnb.face.outputs import output_root
    from hallnb.rig.sim.folder import RIG_NAMES, write_data_folder

    seg, dev = o["segments"], o["device_seed"]
    # notebook 04's networks of the simulated rig of device 0; another device's own root
    root = output_root(out_dir) if dev == 0 else output_root(out_dir) / f"live-device{dev}"
    folder = pipeline.simulated_folder(root)
    path = root / "data" / "models" / RIG_NAMES.get(seg, "?") / "strainnet.npz"
    if path.is_file():
        return LiveModel(read_strainnet(path), path, f"notebook 04's networks ({path})")
    # the training take of the simulated rig alone (its test takes are not needed here)
    write_data_folder(folder, quick=quick, seed=seed, device_seed=dev, segments=(seg,))
    rig = next(r for r in find_rigs(folder) if r.name == RIG_NAMES[seg])
    rig = dataclasses.replace(rig, test=())
    model = pipeline.load_model(rig, root, seed=seed, quick=quick)
    note = (
        f"no networks of notebook 04 found: trained here at the {'quick' if quick else 'full'}"
        f" size on the simulated rig's training take ({path})"
    )
    return LiveModel(model, path, note)
