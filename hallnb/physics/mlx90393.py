"""The Melexis MLX90393 3-axis Hall sensor: settings, counts <-> tesla, noise, timing.

One model used by the simulator, the serial driver and the firmware documentation
(SPEC section 4). All fields in tesla, times in seconds.

Sources: Melexis MLX90393 datasheet (rev. 008): sensitivity table at HALLCONF 0xC,
conversion-time formula, RES offsets, status byte; the simulator's noise figures from SPEC
section 4 ("seen in practice"); the datasheet's own noise figures
(:data:`DATASHEET_NOISE_MG`, what ``hallnb check`` compares a rig's noise with) from the
datasheet's rev. 012, section 13.1, Figures 2 and 3.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from hallnb.errors import InputError

#: Sensitivity at HALLCONF 0xC, RES 0, microtesla per LSB, indexed by GAIN_SEL 0..7.
SENS_XY_UT = (0.751, 0.601, 0.451, 0.376, 0.300, 0.250, 0.200, 0.150)
SENS_Z_UT = (1.210, 0.968, 0.726, 0.605, 0.484, 0.403, 0.323, 0.242)

#: Magnetic range of the Hall plates (datasheet: 5-50 mT depending on axis and gain);
#: fields beyond it saturate. 50 mT is taken for every axis (a stated simplification).
ANALOG_RANGE_T = 50e-3

#: Status byte bits (BURST, WOC are bits 7 and 6).
STATUS_SM = 1 << 5
STATUS_ERROR = 1 << 4
STATUS_SED = 1 << 3
STATUS_RS = 1 << 2

#: Noise RMS per axis (x, y, z) in tesla at the reference setting below (SPEC section 4).
NOISE_REF_T = (0.7e-6, 0.7e-6, 1.2e-6)
#: Reference OSR / DIG_FILT of the noise figures (a stated guess: the banner's defaults).
NOISE_REF_OSR, NOISE_REF_FILT = 0, 2


#: The datasheet's RMS noise of one measurement, (X/Y, Z) in milligauss (0.1 uT), per
#: (OSR, DIG_FILT), at GAIN_SEL 7 and HALLCONF 0xC: Melexis MLX90393 datasheet rev. 012,
#: section 13.1, Figures 2 and 3. The datasheet gives these only as plots (noise against
#: the conversion time, one point per setting) and only at GAIN_SEL 7; the values are a
#: public reading of those plots (to about +-0.5 mG), not checked against the PDF here.
#: (0, 7) is not plotted: :func:`datasheet_field_noise` takes the setting of the nearest
#: conversion time for it. DIG_FILT 0-1 with OSR 0-1 are plotted but not allowed at
#: HALLCONF 0xC.
DATASHEET_NOISE_MG: dict[tuple[int, int], tuple[float, float]] = {
    (0, 0): (51.0, 77.0), (0, 1): (41.0, 61.5), (0, 2): (30.5, 46.5), (0, 3): (23.0, 35.5),
    (0, 4): (16.0, 25.0), (0, 5): (11.5, 17.5), (0, 6): (8.0, 12.5),
    (1, 0): (34.5, 52.5), (1, 1): (28.0, 44.5), (1, 2): (22.0, 33.5), (1, 3): (15.5, 24.5),
    (1, 4): (11.0, 18.0), (1, 5): (8.0, 12.0), (1, 6): (6.0, 9.0), (1, 7): (4.0, 6.5),
    (2, 0): (24.5, 37.5), (2, 1): (20.5, 30.5), (2, 2): (15.5, 24.0), (2, 3): (11.0, 17.0),
    (2, 4): (8.0, 12.0), (2, 5): (5.5, 9.0), (2, 6): (4.0, 6.5), (2, 7): (3.0, 4.5),
    (3, 0): (17.0, 25.5), (3, 1): (14.0, 22.5), (3, 2): (10.5, 16.5), (3, 3): (8.0, 12.0),
    (3, 4): (6.0, 9.0), (3, 5): (4.0, 6.5), (3, 6): (3.0, 5.0), (3, 7): (2.0, 4.0),
}  # fmt: skip


def datasheet_field_noise(osr: int, filt: int) -> np.ndarray:
    """The datasheet's RMS field noise of one x, y, z measurement (T), before quantisation.

    Parameters
    ----------
    osr, filt : int
        OSR 0..3 and DIG_FILT 0..7.

    Returns
    -------
    (3,) array
        Noise of x, y, z (T), from :data:`DATASHEET_NOISE_MG` (1 mG = 0.1 uT); for a
        setting the datasheet does not plot, that of the plotted setting with the nearest
        conversion time.
    """
    key = (int(osr), int(filt))
    if key not in DATASHEET_NOISE_MG:
        if not (0 <= key[0] <= 3 and 0 <= key[1] <= 7):
            raise InputError(f"MLX90393 noise: expected OSR 0..3, DIG_FILT 0..7, got {key}")

        def t_conv(k: tuple[int, int]) -> float:
            return float(2 ** k[0] * (2 + 2 ** k[1]))

        key = min(DATASHEET_NOISE_MG, key=lambda k: abs(np.log(t_conv(k) / t_conv(key))))
    xy, z = DATASHEET_NOISE_MG[key]
    return np.array([xy, xy, z]) * 1e-7


@dataclass(frozen=True)
class MLX90393Settings:
    """Measurement settings of one MLX90393 (registers 0x00 and 0x02).

    Parameters
    ----------
    gain : int
        GAIN_SEL, 0..7 (0 is the least sensitive, widest range).
    res : int or tuple of 3 ints
        RES_X, RES_Y, RES_Z, each 0..3; one int sets all three.
    osr : int
        OSR, 0..3.
    filt : int
        DIG_FILT, 0..7. DIG_FILT 0-1 with OSR 0-1 is not allowed at HALLCONF 0xC.
    hallconf : int
        Only 0xC is modelled (the sensitivity table is for it).
    """

    gain: int = 0
    res: int | tuple[int, int, int] = 1
    osr: int = 0
    filt: int = 2
    hallconf: int = 0xC

    def __post_init__(self) -> None:
        res = self.res
        xyz = tuple(res) if isinstance(res, (tuple, list, np.ndarray)) else (res,) * 3
        object.__setattr__(self, "res", tuple(int(r) for r in xyz))
        for name, n in (("gain", 8), ("osr", 4), ("filt", 8)):
            val = getattr(self, name)
            if int(val) != val or int(val) not in range(n):
                raise InputError(f"MLX90393 {name}: expected 0..{n - 1}, got {val!r}")
        if len(self.res_xyz) != 3 or any(r not in range(4) for r in self.res_xyz):
            raise InputError(f"MLX90393 res: expected 0..3 per axis, got {self.res!r}")
        if self.hallconf != 0xC:
            raise InputError(f"MLX90393 hallconf: only 0xC is modelled, got {self.hallconf:#x}")
        if self.filt <= 1 and self.osr <= 1:
            raise InputError(
                f"MLX90393: DIG_FILT={self.filt} with OSR={self.osr} is not allowed at HALLCONF "
                "0xC (needs DIG_FILT >= 2 or OSR >= 2)"
            )

    @property
    def res_xyz(self) -> tuple[int, int, int]:
        """``res`` per axis: ``__post_init__`` makes it a tuple of three ints."""
        return cast("tuple[int, int, int]", self.res)

    # -------------------------------------------------------------- conversion
    @property
    def sensitivity(self) -> np.ndarray:
        """Tesla per LSB for x, y, z: the table value times ``2**RES``.

        Returns
        -------
        (3,) array
            Sensitivity (T per count).
        """
        base = np.array([SENS_XY_UT[self.gain], SENS_XY_UT[self.gain], SENS_Z_UT[self.gain]])
        return base * 1e-6 * 2.0 ** np.asarray(self.res)

    @property
    def count_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """Smallest and largest signed count per axis after the RES offset.

        RES 0/1 give int16; RES 2 is ``uint16 - 0x8000``; RES 3 is ``uint16 - 0x4000``.

        Returns
        -------
        lo, hi : (3,) int arrays
            Smallest and largest count of x, y, z.
        """
        lo = np.array([-32768 if r < 3 else -0x4000 for r in self.res_xyz])
        hi = np.array([32767 if r < 3 else 0xFFFF - 0x4000 for r in self.res_xyz])
        return lo, hi

    @property
    def full_scale(self) -> np.ndarray:
        """Largest representable |field| per axis: counts range or the analog range.

        Returns
        -------
        (3,) array
            Full scale (T) of x, y, z.
        """
        lo, hi = self.count_limits
        digital = np.minimum(-lo, hi) * self.sensitivity
        return np.minimum(digital, ANALOG_RANGE_T)

    def tesla_to_counts(self, B: np.ndarray) -> np.ndarray:
        """Ideal quantisation: ``(..., 3)`` tesla -> int counts, rounded and clipped.

        The field first saturates at the analog range, then the counts clip at the
        representable range.

        Parameters
        ----------
        B : (..., 3) array
            Field (T).

        Returns
        -------
        (..., 3) int64 array
            Signed counts (after the RES offset).
        """
        B = np.clip(np.asarray(B, dtype=float), -ANALOG_RANGE_T, ANALOG_RANGE_T)
        lo, hi = self.count_limits
        return np.clip(np.rint(B / self.sensitivity), lo, hi).astype(np.int64)

    def counts_to_tesla(self, counts: np.ndarray) -> np.ndarray:
        """Signed counts to tesla.

        Parameters
        ----------
        counts : (..., 3) array
            Signed counts (after the RES offset).

        Returns
        -------
        (..., 3) array
            Field (T).
        """
        return np.asarray(counts, dtype=float) * self.sensitivity

    def clipped(self, counts: np.ndarray) -> np.ndarray:
        """Which counts are at the limits (likely saturated).

        Parameters
        ----------
        counts : (..., 3) array
            Signed counts (after the RES offset).

        Returns
        -------
        (..., 3) bool array
            True at the count limits or at the analog range.
        """
        counts = np.asarray(counts)
        lo, hi = self.count_limits
        sat = np.rint(ANALOG_RANGE_T / self.sensitivity)
        return (counts <= lo) | (counts >= hi) | (np.abs(counts) >= sat)

    # -------------------------------------------------------------- timing and noise
    @property
    def conversion_time_per_axis(self) -> float:
        """Conversion time of one axis (datasheet formula).

        Returns
        -------
        float
            ``67 + 64 * 2**OSR * (2 + 2**DIG_FILT)`` microseconds, in s.
        """
        return (67.0 + 64.0 * 2**self.osr * (2 + 2**self.filt)) * 1e-6

    @property
    def conversion_time(self) -> float:
        """Time of one x, y, z measurement, temperature not included.

        Returns
        -------
        float
            Three times :attr:`conversion_time_per_axis` (s).
        """
        return 3.0 * self.conversion_time_per_axis

    @property
    def noise_rms(self) -> np.ndarray:
        """Noise RMS per axis (T) at these settings.

        The reference figures (0.7, 0.7, 1.2 microtesla) are taken at OSR 0, DIG_FILT 2 and
        scaled by ``sqrt(t_ref / t)`` of the averaging part of the conversion time
        (white noise averaged over longer integration; a stated guess, not a datasheet
        figure). Quantisation is added separately by :meth:`tesla_to_counts`.

        Returns
        -------
        (3,) array
            Noise RMS of x, y, z (T).
        """
        t_ref = 2**NOISE_REF_OSR * (2 + 2**NOISE_REF_FILT)
        t = 2**self.osr * (2 + 2**self.filt)
        return np.asarray(NOISE_REF_T) * np.sqrt(t_ref / t)

    @property
    def datasheet_noise_rms(self) -> np.ndarray:
        """The noise of the reported field per axis (T) that the datasheet leads one to
        expect at these settings: its field noise (:func:`datasheet_field_noise`, given at
        GAIN_SEL 7 and taken as it is at every gain, a stated assumption) and the
        quantisation of one count, ``sensitivity / sqrt(12)``, added in quadrature.

        Returns
        -------
        (3,) array
            Noise RMS of x, y, z (T).
        """
        field = datasheet_field_noise(self.osr, self.filt)
        return np.sqrt(field**2 + self.sensitivity**2 / 12.0)

    def measure(self, B: np.ndarray, rng: np.random.Generator, *, noise: bool = True) -> np.ndarray:
        """Counts that the sensor reports for true fields: noise, then quantisation and
        clipping.

        Parameters
        ----------
        B : (..., 3) array
            True field (T).
        rng : numpy.random.Generator
            Source of the white noise (:attr:`noise_rms`).
        noise : bool
            False: quantisation and clipping only.

        Returns
        -------
        (..., 3) int64 array
            Signed counts (:meth:`tesla_to_counts`).
        """
        B = np.asarray(B, dtype=float)
        if noise:
            B = B + rng.normal(size=B.shape) * self.noise_rms
        return self.tesla_to_counts(B)

    # -------------------------------------------------------------- banner fields
    def banner_fields(self) -> dict[str, str]:
        """The settings as protocol v1 banner fields (docs/protocol.md).

        Returns
        -------
        dict of str to str
            ``gain``, ``res`` (one digit, or ``x:y:z``), ``osr``, ``filt`` and
            ``hallconf`` (hex).
        """
        r = self.res_xyz
        res = str(r[0]) if len(set(r)) == 1 else ":".join(map(str, r))
        return {
            "gain": str(self.gain),
            "res": res,
            "osr": str(self.osr),
            "filt": str(self.filt),
            "hallconf": f"0x{self.hallconf:X}",
        }
