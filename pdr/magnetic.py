"""Magnetometer-aided heading with disturbance detection (issue 4, PDR heading).

The gyro AHRS (``pdr.heading.run_ahrs``) leaves the yaw unobserved: it drifts with the gyro
bias.  A magnetometer observes it where the field is the Earth's.  Indoors it often is not
(steel, electrics): such samples are recognised by a field norm or a dip (inclination) that
differ from the reference field, the test of Afzal, Renaudin & Lachapelle (2011, "Use of
earth's magnetic field for mitigating gyroscope errors regardless of magnetic perturbation",
Sensors 11) in its simplest form.  The reference is the median norm and dip over the record.

With the tilt of the AHRS attitude R = R_world_from_body, the field in the world frame is
m_w = R m_b; its dip is asin(m_w,z / |m_w|) and its horizontal direction has heading
alpha = atan2(-m_w,x, m_w,y) (pdr.heading convention: direction (-sin alpha, cos alpha)).  The
yaw correction c that turns magnetic north onto +Y is the target -alpha; it is followed by a
first-order filter, c_k = c_{k-1} + (1 - exp(-dt / tau)) wrap(-alpha_k - c_{k-1}), at the
undisturbed samples only, and held elsewhere (the gyro alone propagates the heading there).
Before the first undisturbed sample c is that sample's target.  The aided attitude is
Rz(c_k) R_k: the tilt is unchanged, the heading becomes psi + c (magnetic north = +Y,
declination not applied).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from pdr.config import MagHeadingConfig
from pdr.heading import Attitude


@dataclass(frozen=True)
class MagCorrection:
    """Per attitude sample: yaw correction ``c_rad``, whether the field was used, norm and dip."""

    c_rad: np.ndarray  # (N,)
    used: np.ndarray  # (N,) bool
    norm_uT: np.ndarray  # (N,)
    dip_rad: np.ndarray  # (N,)


def field_in_world(R_world_from_body: np.ndarray, mag_body_uT: np.ndarray) -> np.ndarray:
    """(N, 3) magnetic field in the world frame, m_w = R m_b."""
    return np.einsum("nij,nj->ni", np.asarray(R_world_from_body, dtype=float), np.asarray(mag_body_uT, dtype=float))


def magnetic_yaw_correction(attitude: Attitude, mag_t_ns: np.ndarray, mag_body_uT: np.ndarray,
                            config: MagHeadingConfig | None = None) -> MagCorrection:
    """The gated, filtered yaw correction of the module docstring at the attitude's samples.

    The magnetometer is linearly interpolated (per axis) onto ``attitude.t_ns`` (held at the ends).
    """
    config = config or MagHeadingConfig()
    t = np.asarray(attitude.t_ns, dtype=np.int64)
    mt = np.asarray(mag_t_ns, dtype=np.int64)
    mb = np.asarray(mag_body_uT, dtype=float)
    if len(mt) < 1 or mb.shape != (len(mt), 3):
        raise ValueError("magnetic_yaw_correction needs (M,) times and (M, 3) field samples, M >= 1")
    m_b = np.column_stack([np.interp(t.astype(float), mt.astype(float), mb[:, i]) for i in range(3)])
    m_w = field_in_world(attitude.R_world_from_body, m_b)
    norm = np.linalg.norm(m_w, axis=1)
    dip = np.arcsin(np.clip(m_w[:, 2] / np.where(norm > 0, norm, 1.0), -1.0, 1.0))
    target = -np.arctan2(-m_w[:, 0], m_w[:, 1])
    used = ((np.abs(norm - np.median(norm)) < config.max_norm_deviation_uT)
            & (np.abs(dip - np.median(dip)) < math.radians(config.max_dip_deviation_deg)) & (norm > 0))
    c = np.zeros(len(t))
    if used.any():
        dt_s = np.diff(t, prepend=t[0]) / 1e9
        gain = (1.0 - np.exp(-dt_s / config.time_constant_s)).tolist()
        tgt, use = target.tolist(), used.tolist()
        cur = tgt[int(np.argmax(used))]
        out = c
        for k in range(len(t)):
            if use[k]:
                cur += gain[k] * math.remainder(tgt[k] - cur, 2.0 * math.pi)
            out[k] = cur
    return MagCorrection(c_rad=c, used=used, norm_uT=norm, dip_rad=dip)


def mag_aided_attitude(attitude: Attitude, mag_t_ns: np.ndarray, mag_body_uT: np.ndarray,
                       config: MagHeadingConfig | None = None) -> Attitude:
    """Rz(c_k) R_k at every sample of ``attitude`` (module docstring); pass it to ``run_pdr(attitude=)``."""
    corr = magnetic_yaw_correction(attitude, mag_t_ns, mag_body_uT, config)
    R = Rotation.from_euler("z", corr.c_rad[:, None]) * Rotation.from_quat(attitude.q_wxyz[:, [1, 2, 3, 0]])
    return Attitude(np.asarray(attitude.t_ns, dtype=np.int64), R.as_quat()[:, [3, 0, 1, 2]])
