"""hallnb export-header: a strain-network model file as a C header for the board's firmware.

    hallnb export-header OUT/data/models/rig/strainnet.npz firmware/strainnet.h
    hallnb export-header strainnet.npz strainnet.h --prefix hall --force

Reads a model file written by ``StrainNet.save`` or ``StrainNetSet.save`` (``hallnb
reproduce`` writes one per rig, ``OUT/data/models/<rig>/strainnet.npz``) and writes one C99
header: ``static const float`` weights and scalings and ``<prefix>_eval(B, q)`` for one
network, ``<prefix>_seg<i>_eval`` per segment for a set (B in tesla, q in rad/m; float32,
``tanhf`` from ``<math.h>``; docs/strainnet.md, "Export" and "On the board"). A file that
is no model file or is damaged, a model whose Earth compensation the header cannot hold,
a prefix that is no C name, or an existing OUT without ``--force`` is refused with exit
status 1 and nothing written.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from hallnb.errors import InputError
from hallnb.face.cli._args import check_output_file

#: What ``--prefix`` may be: a C identifier.
_C_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export-header",
        help="write a strain-network model file as a C header for the board's firmware",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument(
        "model",
        metavar="MODEL",
        help="model file (.npz) written by StrainNet.save / StrainNetSet.save",
    )
    p.add_argument("out", metavar="OUT", help="the C header to write (.h)")
    p.add_argument(
        "--prefix",
        default="strainnet",
        help="prefix of the C names and the include guard, a C identifier (default strainnet)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing OUT")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the C header of ``args.model`` to ``args.out``.

    Parameters
    ----------
    args : argparse.Namespace
        The options of ``hallnb export-header`` (:func:`register`).

    Returns
    -------
    int
        0 (errors raise :class:`~hallnb.errors.HallnbError`, which the command line turns
        into a message and exit status 1).
    """
    from hallnb.learn import StrainNet, read_strainnet

    if not _C_NAME.fullmatch(args.prefix):
        raise InputError(
            f"--prefix: expected a C identifier ([A-Za-z_][A-Za-z0-9_]*), got {args.prefix!r}"
        )
    out = check_output_file(Path(args.out), "OUT", args.force)
    model = read_strainnet(args.model)
    model.write_c_header(out, args.prefix)
    if isinstance(model, StrainNet):
        what = f"one network, {args.prefix}_eval"
    else:
        what = (
            f"{model.n_segments} networks, {args.prefix}_seg1_eval ... _seg{model.n_segments}_eval"
        )
    print(f"wrote {out} ({what})")
    return 0
