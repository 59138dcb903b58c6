"""The true shape of the simulated rod: a strain field that varies along each segment.

Tendon model (docs/simulator.md): the tendons of segment ``i`` end at its distal end and
the program sets their tensions so that the segment's *mean* strain follows the command
``u_i(t)``. Inside the segment the strain is the moment over the local stiffness, which
varies with the taper of the moulded body and the friction loss of the tendons, so

    q(s, t) = u_i(t) * w_i(X),   w_i(X) = 1 + c1 P1(x) + c2 P2(x),   x = X / L_i,

per strain component, with the Legendre polynomials P1, P2 (zero mean over the segment,
so the segment mean of q is exactly u). The rod's poses come from integrating
``g' = g xi(q(s))^`` with midpoint exponential sub-steps (eq. (2) on each sub-step,
eq. (4) across them), on a grid that holds every point of interest as a node.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hallnb.kernels.lie import exp_se3
from hallnb.kernels.rod import screw_strain
from hallnb.rig.sim.device import SimDevice


def profile_weights(device: SimDevice, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segment index ``(M,)`` and profile weights ``w (M, 3)`` at arc lengths ``s (M,)``."""
    idx, X = device.manipulator.rod.segment_of(np.asarray(s, dtype=float))
    L = np.asarray(device.manipulator.lengths)[idx]
    p1 = 2 * X / L - 1
    p2 = (3 * p1**2 - 1) / 2
    c = device.profile[idx]  # (M, 3, 2)
    return idx, 1 + c[..., 0] * p1[:, None] + c[..., 1] * p2[:, None]


def strain_field(device: SimDevice, u: np.ndarray, s: np.ndarray) -> np.ndarray:
    """True strain ``q (T, M, 3)`` (rad/m) at arc lengths ``s (M,)`` for the segment
    commands ``u (T, N, 3)``."""
    idx, w = profile_weights(device, s)
    return u[:, idx, :] * w


@dataclass(frozen=True)
class Grid:
    """Integration nodes along the rod and the named nodes the simulator reads."""

    nodes: np.ndarray  # (K,) arc lengths, nodes[0] = 0
    seg: np.ndarray  # (K-1,) segment of each interval
    w: np.ndarray  # (K-1, 3) profile weights at interval midpoints
    h: np.ndarray  # (K-1,) interval lengths
    seg_end: np.ndarray  # (N,) node index of each segment's end
    sensor: np.ndarray  # (N,) node index of each sensor
    magnet: np.ndarray  # (N,) node index of each magnet's cross-section
    markers: np.ndarray  # (M,) node index of each marker's cross-section


def make_grid(device: SimDevice) -> Grid:
    man = device.manipulator
    p = device.params
    ends = np.cumsum(man.lengths)
    starts = ends - np.asarray(man.lengths)
    pts = [np.array([0.0]), ends]
    for a, L in zip(starts, man.lengths):
        pts.append(a + L * np.arange(1, p.n_substeps) / p.n_substeps)
    gaps = np.array([lay.d for lay in device.layouts])
    sensor = np.asarray(device.sensor_s)
    for k in range(1, p.n_gap_substeps + 1):
        pts.append(sensor + gaps * k / p.n_gap_substeps)
    pts.append(sensor)
    marker_s = np.array([]) if man.markers is None else man.markers.s_array
    pts.append(marker_s)
    nodes = np.unique(np.round(np.concatenate(pts), 12))
    nodes = nodes[nodes <= ends[-1] + 1e-12]

    def at(v: np.ndarray) -> np.ndarray:
        return np.searchsorted(nodes, np.round(np.asarray(v, dtype=float), 12))

    mid = 0.5 * (nodes[1:] + nodes[:-1])
    seg, w = profile_weights(device, mid)
    return Grid(
        nodes=nodes,
        seg=seg,
        w=w,
        h=np.diff(nodes),
        seg_end=at(ends),
        sensor=at(sensor),
        magnet=at(sensor + gaps),
        markers=at(marker_s).astype(int),
    )


def node_poses(grid: Grid, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses of every node in the rod's base frame ``(T, K, 4, 4)`` and the sub-step
    exponentials ``(T, K-1, 4, 4)``, for commands ``u (T, N, 3)``."""
    q = u[:, grid.seg, :] * grid.w  # (T, K-1, 3) midpoint strains
    steps = exp_se3(screw_strain(q) * grid.h[:, None])
    T, K = u.shape[0], grid.nodes.size
    G = np.empty((T, K, 4, 4))
    G[:, 0] = np.eye(4)
    for k in range(K - 1):  # recursion along the rod, eq. (4)
        G[:, k + 1] = G[:, k] @ steps[:, k]
    return G, steps


def segment_poses(grid: Grid, G: np.ndarray) -> np.ndarray:
    """Each segment's end in its base frame ``(T, N, 4, 4)``, of the node poses ``G``."""
    ends = G[:, grid.seg_end]
    starts = np.concatenate([np.broadcast_to(np.eye(4), (len(G), 1, 4, 4)), ends[:, :-1]], axis=1)
    return np.linalg.solve(starts, ends)


def relative_pose(steps: np.ndarray, a: int, b: int) -> np.ndarray:
    """Pose of node ``b`` in node ``a``'s frame: the product of the sub-steps between."""
    g = steps[:, a]
    for k in range(a + 1, b):
        g = g @ steps[:, k]
    return g
