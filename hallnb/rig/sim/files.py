"""Writing a simulated take folder (docs/data.md) and reading its truth back."""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hallnb.errors import InputError
from hallnb.rig.sim.take import SimTake

#: The files :func:`write_take` writes into a take folder.
TAKE_FILES = ("manipulator.json", "serial.log", "motive.csv", "take.json", "truth.npz")
#: Rows per formatting block of the Motive CSV.
CSV_BLOCK = 20_000


def format_motive_rows(data: np.ndarray) -> str:
    """Frames of a Motive CSV as text: Frame as an integer, every other cell ``%.6f``,
    NaN cells blank, CRLF line endings. Formats whole blocks at once."""
    F, C = data.shape
    fmt = ("%d," + ",".join(["%.6f"] * (C - 1)) + "\r\n") if C > 1 else "%d\r\n"
    parts = []
    for a in range(0, F, CSV_BLOCK):
        block = data[a : a + CSV_BLOCK]
        text = (fmt * len(block)) % tuple(block.ravel().tolist())
        parts.append(text.replace("nan", ""))
    return "".join(parts)


def write_take(take: SimTake, out_dir: str | Path) -> Path:
    """Write ``take`` as a take folder: manipulator.json, serial.log, motive.csv,
    take.json, truth.npz. Returns the folder."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    take.device.manipulator.save(out / "manipulator.json")
    (out / "serial.log").write_bytes(take.serial)
    with open(out / "motive.csv", "w", newline="", encoding="ascii") as fh:
        fh.write(take.motive_header)
        fh.write(format_motive_rows(take.motive_data))
    (out / "take.json").write_text(json.dumps(take.meta, indent=2) + "\n")
    save_npz_fast(out / "truth.npz", take.truth)
    return out


def save_npz_fast(path: Path, arrays: dict) -> None:
    """Like ``numpy.savez_compressed`` (readable by ``numpy.load``) at zlib level 1:
    about three times faster on the truth's float arrays for a slightly larger file."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name, value in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(value), allow_pickle=False)


@dataclass(frozen=True)
class Truth:
    """The truth of a simulated take (evaluation only). Arrays keyed as in ``truth.npz``.

    Clocks: ``mocap_*`` arrays are on the mocap clock (frame ``f`` at ``f / 100`` s);
    ``sensor_*`` arrays have one row per sample the board took (``sensor_seq`` and the
    unwrapped stamp ``sensor_t_us``); the field was sampled at mocap time
    ``sensor_t_meas``. ``micros_unwrapped = clock_offset_us + (1 + clock_drift_ppm *
    1e-6) * 1e6 * t_mocap``. Strains (rad/m) are (torsion, bending y, bending z) per
    segment: ``*_u`` the segment-mean strain, ``*_pcas`` eq. (6) on the true end-to-end
    pose of
    each segment, ``*_field`` the strain field at ``mocap_field_s`` (m). Poses are 4 x 4
    in the world (m), fields in tesla in each sensor's frame. See docs/simulator.md.
    """

    arrays: dict
    meta: dict

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    def __getattr__(self, key: str) -> np.ndarray:
        try:
            return self.__dict__["arrays"][key]
        except KeyError as exc:
            raise AttributeError(key) from exc

    def keys(self) -> list[str]:
        return sorted(self.arrays)

    def mocap_to_micros(self, t_mocap: np.ndarray) -> np.ndarray:
        """Unwrapped board micros() at mocap times (s)."""
        return self.arrays["clock_offset_us"] + (
            1 + self.arrays["clock_drift_ppm"] * 1e-6
        ) * 1e6 * np.asarray(t_mocap, dtype=float)

    def micros_to_mocap(self, micros_unwrapped: np.ndarray) -> np.ndarray:
        """Mocap time (s) of unwrapped board micros()."""
        scale = 1 + self.arrays["clock_drift_ppm"] * 1e-6
        return (np.asarray(micros_unwrapped, float) - self.arrays["clock_offset_us"]) / (
            scale * 1e6
        )


def read_truth(path: str | Path) -> Truth:
    """Read ``truth.npz`` (a take folder or the file itself) into a :class:`Truth`."""
    path = Path(path)
    if path.is_dir():
        path = path / "truth.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError as exc:
        raise InputError(f"{path}: no truth file (truth.npz of a simulated take)") from exc
    except (ValueError, OSError) as exc:
        raise InputError(f"{path}: not a readable .npz file ({exc})") from exc
    meta = json.loads(str(arrays.pop("meta_json"))) if "meta_json" in arrays else {}
    return Truth(arrays=arrays, meta=meta)
