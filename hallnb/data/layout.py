"""The marker-layout study: how well eq. (7) pins the strains down for a layout (its
conditioning and Cramér-Rao bound, SPEC section 6), per layout and for a rig's own markers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from hallnb.errors import InputError
from hallnb.kernels.lanes import MarkerKinematics
from hallnb.kernels.manipulator import MARKER_LAYOUTS, Manipulator, MarkerLayout
from hallnb.kernels.rod import STRAIN_AXES, Rod


def marker_conditioning(
    rod: Rod, layout: MarkerLayout, q: np.ndarray, sigma: float = 2e-4
) -> tuple[np.ndarray, np.ndarray]:
    """Conditioning of eq. (7) at strains ``q``.

    Parameters
    ----------
    q : (K, N, 3) strains (rad/m).
    sigma : marker noise (m, standard deviation per coordinate).

    Returns
    -------
    sigma_min : (K,) smallest singular value of the ``3M x 3N`` marker Jacobian
        (m per rad/m).
    crb_std : (K, N, 3) Cramér-Rao bound of the strains' standard deviation,
        ``sqrt(diag(sigma^2 (J^T J)^-1))`` (rad/m); ``inf`` along a null direction.
    """
    q = rod.check_q(q).reshape(-1, rod.n_segments, 3)
    _, J = MarkerKinematics(rod, layout).points_and_jacobian(q)
    Jf = J.reshape(J.shape[0], -1, J.shape[-1])
    sv = np.linalg.svd(Jf, compute_uv=False)
    smin = sv[:, -1]
    good = sv > 1e-9 * sv[:, :1]
    _, _, Vt = np.linalg.svd(Jf, full_matrices=False)
    inv = np.where(good, 1.0 / np.where(good, sv, 1.0) ** 2, 0.0)
    var = np.einsum("kji,kj->ki", Vt * Vt, inv)
    null = np.einsum("kji,kj->ki", Vt * Vt, (~good).astype(float)) > 1e-9
    var = np.where(null, np.inf, var)
    return smin, sigma * np.sqrt(var).reshape(-1, rod.n_segments, 3)


def conditioning_table(
    layouts: dict[str, MarkerLayout] | None = None,
    rod: Rod | None = None,
    *,
    sigma: float = 2e-4,
    n_samples: int = 200,
    q_max: float = 10.0,
    seed: int = 0,
) -> pd.DataFrame:
    """The marker-layout conditioning study of SPEC section 6, as a tidy table.

    Strains are drawn uniformly in ``[-q_max, q_max]`` rad/m (``n_samples`` frames, seeded).
    One row per (layout, segment, axis): the median smallest singular value of the Jacobian
    over the samples and at the straight rod (m per rad/m, the same for all rows of a
    layout), the median and RMS Cramér-Rao bound of that strain over the samples and its
    value at the straight rod (rad/m) for marker noise ``sigma``, and whether the layout is
    well posed (non-singular over the samples and at the straight reference pose, where
    every take starts). Markers on the centreline see torsion only through the helix a
    bent, twisted segment makes: their Jacobian is singular at the straight rod and
    weak near it.

    Parameters
    ----------
    layouts : dict of str to MarkerLayout, optional
        The layouts by name; :data:`hallnb.kernels.manipulator.MARKER_LAYOUTS` by default.
    rod : Rod, optional
        The segments; three of 80 mm by default.
    sigma : float
        Marker noise (m, standard deviation per coordinate).
    n_samples : int
        Sampled strain frames.
    q_max : float
        Bound of the uniform strains (rad/m).
    seed : int
        Seed of the samples (:func:`numpy.random.default_rng`).

    Returns
    -------
    DataFrame
        Columns ``layout``, ``segment`` (1-based), ``axis``,
        ``sigma_min_median_m_per_rad_per_m``, ``sigma_min_straight_m_per_rad_per_m``,
        ``crb_std_median_rad_per_m``, ``crb_std_rms_rad_per_m``,
        ``crb_std_straight_rad_per_m`` and ``well_posed``.
    """
    layouts = MARKER_LAYOUTS if layouts is None else layouts
    rod = Rod((0.08, 0.08, 0.08)) if rod is None else rod
    q = _condition_samples(rod, n_samples, q_max, seed)
    rows = []
    for name, layout in layouts.items():
        smin, crb = marker_conditioning(rod, layout, q, sigma)
        s0, crb0 = marker_conditioning(rod, layout, np.zeros((1, rod.n_segments, 3)), sigma)
        posed = bool(np.all(np.isfinite(crb)) and np.all(np.isfinite(crb0)))
        posed &= bool(np.median(smin) > 1e-9 and s0[0] > 1e-9)
        for i in range(rod.n_segments):
            for a, axis in enumerate(STRAIN_AXES):
                c = crb[:, i, a]
                rows.append(
                    {
                        "layout": name,
                        "segment": i + 1,
                        "axis": axis,
                        "sigma_min_median_m_per_rad_per_m": float(np.median(smin)),
                        "sigma_min_straight_m_per_rad_per_m": float(s0[0]),
                        "crb_std_median_rad_per_m": float(np.median(c)),
                        "crb_std_rms_rad_per_m": float(np.sqrt(np.mean(c**2))),
                        "crb_std_straight_rad_per_m": float(crb0[0, i, a]),
                        "well_posed": posed,
                    }
                )
    return pd.DataFrame(rows)


def _condition_samples(rod: Rod, n_samples: int, q_max: float, seed: int) -> np.ndarray:
    """The strains of the conditioning study: ``(n_samples, N, 3)`` uniform in ``+-q_max``."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-q_max, q_max, (n_samples, rod.n_segments, 3))


@dataclass(frozen=True, eq=False)
class LayoutCheck:
    """The conditioning of eq. (7) for one manipulator's marker layout
    (:func:`check_marker_layout`).

    Attributes
    ----------
    table : DataFrame
        :func:`conditioning_table`'s rows for the layout (per segment and axis), with
        ``over_bound`` where the median Cramér-Rao bound exceeds ``max_bound``.
    candidates : DataFrame
        Per flagged segment, one added marker at each position tried (``segment``,
        ``s_m`` (m), ``angle_deg``, ``radius_m`` (m)) and the segment's worst median
        bound before and with it (``bound_before``, ``bound_after``, rad/m).
    messages : list of str
        What to tell the user (empty when every segment is within the bound and the
        layout is well posed).
    max_bound : float
        The bound the medians were held to (rad/m).
    """

    table: pd.DataFrame
    candidates: pd.DataFrame
    messages: list[str]
    max_bound: float

    @property
    def ok(self) -> bool:
        """Whether there is nothing to tell the user (no message)."""
        return not self.messages

    def results(self) -> dict:
        """An entry for :func:`hallnb.face.outputs.record_results` (the report shows it).

        Returns
        -------
        dict
            ``well_posed``, ``crb_median_worst_per_segment`` (rad/m), ``max_bound_rad_per_m``,
            ``warnings`` and, where a segment was flagged, ``suggested_marker`` (the best
            candidate per segment, mm and deg).
        """
        worst = self.table.groupby("segment")["crb_std_median_rad_per_m"].max()
        out: dict = {
            "well_posed": bool(self.table["well_posed"].all()),
            "crb_median_worst_per_segment": {
                "ours": [float(v) for v in worst.to_numpy()],
                "unit": "rad/m",
                "labels": [f"segment {int(i)}" for i in worst.index],
            },
            "max_bound_rad_per_m": float(self.max_bound),
            "warnings": list(self.messages),
        }
        if len(self.candidates):
            best = self.candidates.loc[self.candidates.groupby("segment")["bound_after"].idxmin()]
            out["suggested_marker"] = [
                {
                    "segment": int(r.segment),
                    "s_mm": 1e3 * float(r.s_m),
                    "angle_deg": float(r.angle_deg),
                    "radius_mm": 1e3 * float(r.radius_m),
                    "crb_before_rad_per_m": float(r.bound_before),
                    "crb_after_rad_per_m": float(r.bound_after),
                }
                for r in best.itertuples()
            ]
        return out


def check_marker_layout(
    manipulator: Manipulator,
    *,
    sigma: float = 2e-4,
    n_samples: int = 200,
    q_max: float = 10.0,
    seed: int = 0,
    max_bound: float = 1.0,
    fractions: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0),
    angles_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0),
) -> LayoutCheck:
    """The conditioning and Cramér-Rao bound of eq. (7) for a manipulator's own markers.

    :func:`conditioning_table` for ``manipulator.markers`` on ``manipulator.rod`` (marker
    noise ``sigma``, strains uniform in ``+-q_max``, ``n_samples`` seeded frames and the
    straight rod). A segment whose median bound exceeds ``max_bound`` rad/m on any axis is
    flagged: one marker is added at ``fractions`` of its length from its start, at
    ``angles_deg`` about the axis and at the existing markers' median distance from the
    centreline (12 mm if all are on it), and the position that lowers the segment's worst
    median bound most is suggested. A layout that is singular (not ``well_posed``) is
    flagged too. Nothing is raised or warned through :mod:`warnings`: the messages are
    returned for the caller to print and record.

    Parameters
    ----------
    manipulator : Manipulator
        A rig with markers (``manipulator.markers``).
    sigma, n_samples, q_max, seed
        As :func:`conditioning_table` (m, -, rad/m, -).
    max_bound : float
        The largest median Cramér-Rao bound of a strain that passes (rad/m).
    fractions : tuple of float
        Where a candidate marker goes along a flagged segment, as fractions of its length
        from its start.
    angles_deg : tuple of float
        Where it goes about the rod axis (deg).

    Returns
    -------
    LayoutCheck
    """
    layout = manipulator.markers
    if layout is None:
        raise InputError(
            f"check_marker_layout: expected a manipulator with markers (eq. (7)), got "
            f"{manipulator.name!r} without (a tip body: eq. (6))"
        )
    rod = manipulator.rod
    name = manipulator.name
    tab = conditioning_table(
        {name: layout}, rod, sigma=sigma, n_samples=n_samples, q_max=q_max, seed=seed
    )
    tab["over_bound"] = tab["crb_std_median_rad_per_m"] > max_bound
    q = _condition_samples(rod, n_samples, q_max, seed)  # the frames of the table
    radii = np.hypot(layout.p_array[:, 1], layout.p_array[:, 2])
    radius = float(np.median(radii[radii > 0])) if np.any(radii > 0) else 12e-3
    messages, rows = [], []
    if not bool(tab["well_posed"].iloc[0]):
        messages.append(
            f"{name}: the marker layout is singular (the marker Jacobian of eq. (7) loses "
            "rank over the sampled strains or at the straight rod, where every take "
            "starts): some strains cannot be told apart from the markers"
        )
    for seg, grp in tab[tab["over_bound"]].groupby("segment"):
        worst = grp.loc[grp["crb_std_median_rad_per_m"].idxmax()]
        before = float(worst["crb_std_median_rad_per_m"])
        tried = _candidate_markers(
            rod, layout, q, sigma, int(seg), before, radius, fractions, angles_deg
        )
        rows += tried
        best = min(tried, key=lambda r: r["bound_after"])
        messages.append(
            f"{name}, segment {int(seg)}: the Cramér-Rao bound of {worst['axis']} is "
            f"{before:.2f} rad/m for {1e3 * sigma:g} mm marker noise (median "
            f"over strains in +-{q_max:g} rad/m), above {max_bound:g} rad/m: the markers pin "
            f"this segment's strains down poorly. One more marker at s = "
            f"{1e3 * best['s_m']:.0f} mm ({1e3 * radius:.0f} mm off the axis at "
            f"{best['angle_deg']:.0f} deg) lowers the segment's worst bound to "
            f"{best['bound_after']:.2f} rad/m (best of {len(tried)} positions tried)"
        )
    cand = pd.DataFrame(
        rows, columns=["segment", "s_m", "angle_deg", "radius_m", "bound_before", "bound_after"]
    )
    return LayoutCheck(tab, cand, messages, float(max_bound))


def _candidate_markers(
    rod: Rod,
    layout: MarkerLayout,
    q: np.ndarray,
    sigma: float,
    segment: int,
    before: float,
    radius: float,
    fractions: tuple[float, ...],
    angles_deg: tuple[float, ...],
) -> list[dict]:
    """One added marker on ``segment`` (1-based) at each of ``fractions`` of its length
    and ``angles_deg`` about the axis, ``radius`` (m) off it: per position, the segment's
    worst median Cramér-Rao bound (rad/m) over the strains ``q (K, N, 3)`` with it."""
    i = segment - 1
    start = float(np.asarray(rod.segment_starts, dtype=float)[i])
    rows = []
    for f in fractions:
        s_new = float(start + f * rod.lengths[i])
        for a in angles_deg:
            ar = np.deg2rad(a)
            p_new = (0.0, radius * np.cos(ar), radius * np.sin(ar))
            trial = MarkerLayout(
                (*layout.names, "candidate"), (*layout.s, s_new), (*layout.p_local, p_new)
            )
            _, crb = marker_conditioning(rod, trial, q, sigma)
            after = float(np.max(np.median(crb[:, i, :], axis=0)))
            rows.append(
                {
                    "segment": segment,
                    "s_m": s_new,
                    "angle_deg": float(a),
                    "radius_m": radius,
                    "bound_before": before,
                    "bound_after": after,
                }
            )
    return rows
