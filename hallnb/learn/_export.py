"""Exports of a trained strain network: a torch module (which
:class:`~hallnb.learn.strainnet.StrainNet` saves as TorchScript and with ``torch.export``)
and a C header that the board's firmware evaluates (docs/strainnet.md).

Each export is the whole map, field (T) -> strains (rad/m): input scaling, network and
output scaling, as :meth:`hallnb.learn.strainnet.StrainNet.predict`.
"""

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch

from hallnb import __version__
from hallnb.errors import InputError
from hallnb.learn._mlp import DTYPE

if TYPE_CHECKING:
    from hallnb.learn.strainnet import StrainNet


class _Scaled(torch.nn.Module):
    """Scaling + network + reverse scaling as a torch module (for TorchScript/export)."""

    # torch.jit.script reads these annotations: this module has no
    # ``from __future__ import annotations``, so they are types, not strings
    xmin: torch.Tensor
    xgain: torch.Tensor
    ymin: torch.Tensor
    ygain: torch.Tensor

    def __init__(self, net: "StrainNet") -> None:
        super().__init__()
        self.n_layers = len(net._shapes)
        for name, t in zip(("xmin", "xgain", "ymin", "ygain"), _scaling_arrays(net)):
            self.register_buffer(name, torch.as_tensor(t, dtype=DTYPE))
        self.layers = torch.nn.ModuleList()
        params = net._params()
        for i, (m, n) in enumerate(net._shapes):
            lin = torch.nn.Linear(n, m, dtype=DTYPE)
            with torch.no_grad():
                lin.weight.copy_(params[2 * i])
                lin.bias.copy_(params[2 * i + 1])
            self.layers.append(lin)
        self.act = torch.nn.Tanh()

    def forward(self, B: torch.Tensor) -> torch.Tensor:
        a = (B - self.xmin) * self.xgain - 1.0
        for i, lin in enumerate(self.layers):
            a = lin(a)
            if i < self.n_layers - 1:
                a = self.act(a)
        return (a + 1.0) / self.ygain + self.ymin


def _scaling_arrays(net: "StrainNet") -> tuple[np.ndarray, ...]:
    _, xs, ys, _ = net._fitted()
    return xs.xmin, xs.gain, ys.xmin, ys.gain


def _c_array(name: str, a: np.ndarray) -> str:
    a = np.asarray(a, dtype=np.float32)

    def num(v: float) -> str:
        if not np.isfinite(v):
            raise InputError(f"C export: {name} holds a non-finite value {v}")
        t = f"{float(v):.9g}"
        return (t if ("." in t or "e" in t) else t + ".0") + "f"  # "0f" is not C

    if a.ndim == 1:
        body = ", ".join(num(v) for v in a)
        return f"static const float {name}[{a.shape[0]}] = {{{body}}};"
    rows = ",\n    ".join("{" + ", ".join(num(v) for v in r) + "}" for r in a)
    return f"static const float {name}[{a.shape[0]}][{a.shape[1]}] = {{\n    {rows}\n}};"


def _c_net(net: "StrainNet", pre: str) -> list[str]:
    """C lines of one network: its arrays ``<pre>_XMIN ... <pre>_b<k>`` and
    ``<pre>_eval``."""
    lines: list[str] = []
    p = net.weights()
    n_layers = len(p) // 2
    xmin, xgain, ymin, ygain = _scaling_arrays(net)
    md = net.metadata
    lines.append(
        f"/* {pre}: {net.name or 'network'}, layers 3-{'-'.join(map(str, net.hidden))}-3,"
        f" training data sha256 {str(md.get('train_data_sha256', ''))[:16]} */"
    )
    for nm, arr in (("XMIN", xmin), ("XGAIN", xgain), ("YMIN", ymin), ("YGAIN", ygain)):
        lines.append(_c_array(f"{pre}_{nm}", arr))
    for i in range(n_layers):
        lines.append(_c_array(f"{pre}_W{i + 1}", p[2 * i]))
        lines.append(_c_array(f"{pre}_b{i + 1}", p[2 * i + 1]))
    width = max((*net.hidden, 3))
    lines += [
        f"static void {pre}_eval(const float B[3], float q[3])",
        "{",
        f"    float a[{width}], z[{width}];",
        "    int i, j;",
        f"    for (i = 0; i < 3; ++i) a[i] = (B[i] - {pre}_XMIN[i]) * {pre}_XGAIN[i] - 1.0f;",
    ]
    sizes = [3, *net.hidden, 3]
    for li in range(n_layers):
        m, n = sizes[li + 1], sizes[li]
        act = "tanhf(s)" if li < n_layers - 1 else "s"
        lines += [
            f"    for (i = 0; i < {m}; ++i) {{",
            f"        float s = {pre}_b{li + 1}[i];",
            f"        for (j = 0; j < {n}; ++j) s += {pre}_W{li + 1}[i][j] * a[j];",
            f"        z[i] = {act};",
            "    }",
            f"    for (i = 0; i < {m}; ++i) a[i] = z[i];",
        ]
    return [
        *lines,
        f"    for (i = 0; i < 3; ++i) q[i] = (a[i] + 1.0f) / {pre}_YGAIN[i] + {pre}_YMIN[i];",
        "}",
        "",
    ]


def c_header(nets: Sequence["StrainNet"], prefixes: Sequence[str], guard: str) -> str:
    """The C header of ``nets`` (one ``<prefix>_eval`` each) inside an include guard.

    Parameters
    ----------
    nets : sequence of StrainNet
        Fitted networks.
    prefixes : sequence of str
        The C name prefix of each network.
    guard : str
        Stem of the include guard (``<GUARD>_H``).

    Returns
    -------
    str
        The header's text: ``static const float`` arrays and ``static void
        <prefix>_eval(const float B[3], float q[3])`` per network (B in T, q in rad/m).
    """
    g = "".join(c if c.isalnum() else "_" for c in guard).upper() + "_H"
    lines = [
        f"/* Strain network(s) exported by hallnb {__version__}: field (T) -> strains (rad/m).",
        " * Evaluate with <prefix>_eval(B, q); B = (Bx, By, Bz) in tesla in the sensor frame,",
        " * q = (torsion, bending y, bending z) in rad/m. float32; needs <math.h> (tanhf). */",
        f"#ifndef {g}",
        f"#define {g}",
        "#include <math.h>",
        "",
    ]
    for net, pre in zip(nets, prefixes):
        lines += _c_net(net, pre)
    lines.append(f"#endif /* {g} */")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------
# From a whole recording: split in time and train
# --------------------------------------------------------------------------------------
