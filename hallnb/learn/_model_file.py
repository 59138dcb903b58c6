"""The strain-network model file: an ``.npz`` of plain float64 arrays plus a JSON header.

No pickle: members are read with bounded sizes and checked ``.npy`` headers, the header
names the kind of file (one network or a set) and its format version, and a SHA-256
over header and arrays detects any change after saving (docs/strainnet.md).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from hallnb.errors import HallnbError, InputError

#: Version of the saved file layout; a file of another version is refused.
FORMAT_VERSION = 1

MAGIC = "hallnb-strainnet"
MAGIC_SET = "hallnb-strainnet-set"
#: Largest model file read (bytes): a network set of tens of networks with long training
#: histories is well under a megabyte.
MAX_MODEL_FILE_BYTES = 64 << 20
#: Largest member of a model file, as declared in the zip directory and as read (bytes).
MAX_MODEL_MEMBER_BYTES = 16 << 20
#: Most members a model file may have (five arrays per network, a header, a checksum).
MAX_MODEL_MEMBERS = 1000
#: Most bytes all members together may hold uncompressed, as declared and as read.
MAX_MODEL_TOTAL_BYTES = 64 << 20


#: One network's arrays in a model file, each under its prefix (``""`` or ``"net<i>/"``).
NET_ARRAYS = ("theta", "x_min", "x_max", "y_min", "y_max")


class ModelFileError(HallnbError, ValueError):
    """A saved network file is not one, is damaged, or does not match its checksum."""


def plain(v: Any) -> Any:
    """Dataclasses, numpy values and tuples as JSON-ready values.

    Parameters
    ----------
    v : object
        Any value of a model's metadata.

    Returns
    -------
    object
        Dicts, lists, numbers and strings only (non-finite floats as strings).
    """
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return plain(dataclasses.asdict(v))
    if isinstance(v, dict):
        return {str(k): plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return plain(v.tolist())
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return plain(v.item())
    if isinstance(v, float) and not np.isfinite(v):
        return str(v)  # strict JSON has no inf / nan
    return v


def check_net_arrays(
    arrays: dict[str, np.ndarray], prefix: str, src: str, n_params: int, hidden: tuple[int, ...]
) -> None:
    """Check one network's arrays ``<prefix>theta``, ``x_min`` ... ``y_max``.

    Parameters
    ----------
    arrays : dict of str to array
        The file's arrays.
    prefix : str
        The network's prefix (``""`` or ``"net<i>/"``).
    src : str
        The file, named in errors.
    n_params : int
        Weights the network's ``hidden`` sizes need.
    hidden : tuple of int
        Its hidden layer sizes.

    Raises
    ------
    ModelFileError
        Naming the file and the arrays, unless there are ``n_params`` weights, ``(3,)``
        scalings, ``x_min < x_max`` and ``y_min <= y_max``.
    """
    theta, x0, x1, y0, y1 = (arrays[f"{prefix}{k}"] for k in NET_ARRAYS)
    if theta.shape != (n_params,) or any(a.shape != (3,) for a in (x0, x1, y0, y1)):
        shapes = {k: arrays[f"{prefix}{k}"].shape for k in NET_ARRAYS}
        raise ModelFileError(
            f"{src}: expected {n_params} weights ({prefix}theta) for "
            f"hidden={hidden} and (3,) scaling arrays, got shapes {shapes}"
        )
    bad = np.flatnonzero(~(x0 < x1))
    if bad.size:
        raise ModelFileError(
            f"{src}: {prefix}x_min and {prefix}x_max: expected the training range of "
            f"the field, x_min < x_max on every axis, got x_min {x0.tolist()} and "
            f"x_max {x1.tolist()} (axis {'xyz'[int(bad[0])]})"
        )
    if np.any(y0 > y1):
        raise ModelFileError(
            f"{src}: {prefix}y_min and {prefix}y_max: expected the training range of the "
            f"strains, y_min <= y_max, got {y0.tolist()} and {y1.tolist()}"
        )


def _digest(arrays: dict[str, np.ndarray], header_json: str) -> str:
    h = hashlib.sha256(header_json.encode())
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k], dtype=np.float64)
        h.update(k.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write(path: str | Path, magic: str, arrays: dict[str, np.ndarray], net: dict) -> Path:
    """Write a model file: ``arrays`` and a JSON header checked by a SHA-256.

    Parameters
    ----------
    path : str or Path
        The ``.npz`` file to write.
    magic : str
        :data:`MAGIC` (one network) or :data:`MAGIC_SET`.
    arrays : dict of str to array
        Weights and scalings.
    net : dict
        The header's ``net`` entry.

    Returns
    -------
    Path

    Raises
    ------
    InputError
        Naming the file and the array, when a value is NaN or infinite (nothing written).
    """
    path = Path(path)
    arrays = {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}
    for k, a in arrays.items():
        n_bad = int(a.size - np.count_nonzero(np.isfinite(a)))
        if n_bad:
            raise InputError(
                f"{path}: refusing to save array {k!r}: expected finite weights and scaling,"
                f" got {n_bad} NaN or infinite values"
            )
    header_json = json.dumps(
        {"magic": magic, "format_version": FORMAT_VERSION, "net": net}, sort_keys=True
    )
    digest = _digest(arrays, header_json)
    buf = io.BytesIO()
    np.savez(
        buf,
        __header__=np.frombuffer(header_json.encode(), dtype=np.uint8),
        __sha256__=np.frombuffer(digest.encode(), dtype=np.uint8),
        **arrays,  # type: ignore[arg-type]  # numpy's stub types **kwds like allow_pickle
    )
    path.write_bytes(buf.getvalue())
    return path


def read(path: str | Path, magic: str | None) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays and the header of a file written by :func:`write`, checked.

    Parameters
    ----------
    path : str or Path
        The ``.npz`` file.
    magic : str or None
        The kind of file expected (one network or a set); None: either.

    Returns
    -------
    arrays : dict of str to float64 array
        The weights and scalings (finite).
    header : dict
        The JSON header (``magic``, ``format_version``, ``net``).

    Raises
    ------
    ModelFileError
        Naming the file, for anything but a complete, undamaged file of this format.
    """
    path = Path(path)
    data = _load_npz(path)
    header_json, header, stored = _header(path, data, magic)
    for k, a in data.items():
        if a.dtype.kind != "f":
            raise ModelFileError(
                f"{path}: array {k!r}: expected real floating-point weights and scaling "
                f"(float64, as StrainNet.save writes), got dtype {a.dtype}"
            )
    try:
        digest = _digest(data, header_json)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{path}: expected arrays of numbers, got {exc}") from exc
    if digest != stored:
        raise ModelFileError(
            f"{path}: checksum mismatch: the weights or header were changed after saving"
        )
    data = {k: np.asarray(v, dtype=np.float64) for k, v in data.items()}
    for k, a in data.items():
        n_bad = int(a.size - np.count_nonzero(np.isfinite(a)))
        if n_bad:
            raise ModelFileError(
                f"{path}: array {k!r} holds {n_bad} NaN or infinite values; expected finite"
                " weights and scaling"
            )
    return data, header


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` file ``path`` (no pickle); :class:`ModelFileError` if
    it is missing, unreadable, larger than the limits or not an ``.npz`` with a header
    and a checksum.

    Nothing is read beyond the limits before it is checked: the file's size
    (:data:`MAX_MODEL_FILE_BYTES`), the number of members (:data:`MAX_MODEL_MEMBERS`),
    each member's uncompressed size as the zip directory declares it and as it is read
    (:data:`MAX_MODEL_MEMBER_BYTES`, a bounded read) and all of them together
    (:data:`MAX_MODEL_TOTAL_BYTES`), and each array's size as its
    ``.npy`` header declares it against the bytes that are there."""
    if not path.is_file():
        raise ModelFileError(f"{path}: no such file")
    try:
        size = path.stat().st_size
        if size > MAX_MODEL_FILE_BYTES:
            raise ModelFileError(
                f"{path}: {size} bytes, more than a strain-network file has (at most "
                f"{MAX_MODEL_FILE_BYTES} bytes)"
            )
        raw = path.read_bytes()
    except OSError as exc:
        raise ModelFileError(f"{path}: cannot read the file ({exc})") from exc
    try:
        data = _npz_members(path, raw)
    except ModelFileError:
        raise
    except Exception as exc:
        # A damaged zip or .npy header fails in many ways: zipfile raises BadZipFile,
        # NotImplementedError (an unknown compression method) or RuntimeError (the
        # encryption flag), numpy ValueError, EOFError or OSError. All of them mean the
        # same thing here.
        raise ModelFileError(
            f"{path}: not a hallnb strain-network file (expected an .npz written by"
            f" StrainNet.save): {type(exc).__name__}: {exc}"
        ) from exc
    if "__header__" not in data or "__sha256__" not in data:
        raise ModelFileError(f"{path}: not a hallnb strain-network file (no header)")
    return data


def _npz_members(path: Path, raw: bytes) -> dict[str, np.ndarray]:
    """The arrays of the zip archive ``raw``, each read with the limits of
    :func:`_load_npz`."""
    with zipfile.ZipFile(io.BytesIO(raw)) as zf:
        infos = zf.infolist()
        if len(infos) > MAX_MODEL_MEMBERS:
            raise ModelFileError(
                f"{path}: {len(infos)} members, more than a strain-network file has (at "
                f"most {MAX_MODEL_MEMBERS})"
            )
        for info in infos:
            if info.file_size > MAX_MODEL_MEMBER_BYTES:
                raise ModelFileError(
                    f"{path}: member {info.filename!r} declares {info.file_size} bytes "
                    f"uncompressed, more than a strain-network file holds (at most "
                    f"{MAX_MODEL_MEMBER_BYTES}); refused before reading it"
                )
        declared = sum(info.file_size for info in infos)
        if declared > MAX_MODEL_TOTAL_BYTES:
            raise ModelFileError(
                f"{path}: its {len(infos)} members declare {declared} bytes uncompressed "
                f"together, more than a strain-network file holds (at most "
                f"{MAX_MODEL_TOTAL_BYTES}); refused before reading them"
            )
        data = {}
        total = 0
        for info in infos:
            with zf.open(info) as fh:
                blob = fh.read(MAX_MODEL_MEMBER_BYTES + 1)
            total += len(blob)
            if len(blob) > MAX_MODEL_MEMBER_BYTES or total > MAX_MODEL_TOTAL_BYTES:
                raise ModelFileError(
                    f"{path}: member {info.filename!r} holds more than "
                    f"{MAX_MODEL_MEMBER_BYTES} bytes uncompressed, or the members so far "
                    f"more than {MAX_MODEL_TOTAL_BYTES} together (its directory entry says "
                    f"{info.file_size})"
                )
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            data[name] = _npy_array(path, info.filename, blob)
    return data


def _npy_array(path: Path, member: str, blob: bytes) -> np.ndarray:
    """The array of one ``.npy`` member, its header checked against its bytes (no pickle,
    no allocation of what the header merely claims)."""
    fh = io.BytesIO(blob)
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
    else:
        raise ModelFileError(f"{path}: member {member!r}: .npy format {version} not read")
    if dtype.hasobject:
        raise ModelFileError(f"{path}: member {member!r}: expected numbers, got Python objects")
    count = math.prod(int(n) for n in shape)
    have = len(blob) - fh.tell()
    if count * dtype.itemsize != have:
        raise ModelFileError(
            f"{path}: member {member!r}: its header declares shape {shape} of {dtype} "
            f"({count * dtype.itemsize} bytes), the member holds {have}"
        )
    arr = np.frombuffer(blob, dtype=dtype, count=count, offset=fh.tell()).copy()
    return arr.reshape(shape, order="F" if fortran else "C")


def _header(path: Path, data: dict[str, np.ndarray], magic: str | None) -> tuple[str, dict, str]:
    """The JSON text, the parsed header and the stored checksum, popped from ``data``;
    checks the magic (the kind ``magic`` if given) and the format version."""
    try:
        header_json = data.pop("__header__").tobytes().decode()
        stored = data.pop("__sha256__").tobytes().decode()
        header = json.loads(header_json)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{path}: unreadable header ({exc})") from exc
    except RecursionError as exc:
        raise ModelFileError(f"{path}: unreadable header (JSON nested too deep)") from exc
    if not isinstance(header, dict) or header.get("magic") not in (MAGIC, MAGIC_SET):
        raise ModelFileError(f"{path}: not a hallnb strain-network file (wrong magic)")
    if header.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(
            f"{path}: format version {header.get('format_version')!r}, this hallnb reads"
            f" {FORMAT_VERSION}"
        )
    if magic is not None and header["magic"] != magic:
        want = "one network (StrainNet)" if magic == MAGIC else "a set (StrainNetSet)"
        raise ModelFileError(f"{path}: expected {want}, got {header['magic']!r}")
    return header_json, header, stored


# --------------------------------------------------------------------------------------
# C header for the firmware
# --------------------------------------------------------------------------------------
