"""Compiled (numba) kernels for the sensor models' per-sweep arithmetic.

The compiled code is cached beside this module (``__pycache__``, ``cache=True``), keyed by this
file and holding the module's import name (``tdcr....``): a change of either recompiles it.

The simulation evaluates a few hundred tiny sensor computations per simulated
second; in numpy each costs a few dozen array calls of overhead. These
kernels do the same arithmetic in one loop each. Their definitions, and the
reference each is tested against (``tests/plants/sim/test_fast_sensors.py``):

* :func:`ambient_field_S`: Earth field plus the servo rotors' point dipoles at
  each magnetometer, in its board frame (reference: ``coil.dipole_field`` and
  plain rotation matrices).
* :func:`game_rotation_report`: Rz(psi) R_tilt q_WS with w >= 0 (reference:
  scipy ``Rotation``).
* :func:`magnetometer_bits`: soft iron, hard iron, noise and LSB rounding
  (reference: the same formula in numpy).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def ambient_field_S(p_WS, R_WS, mag_offset_S, spool_rad, motor_pos_W, motor_radial, gear_ratio, dipole_A_m2,
                    earth_W):  # pragma: no cover - compiled
    """Ambient field at each magnetometer in its board frame, (k, 3) T.

    Parameters
    ----------
    p_WS, R_WS : (k, 3), (k, 3, 3) board poses in the world
    mag_offset_S : (k, 3) magnetometer chip position on its board
    spool_rad : (k, m) spool angles when each conversion ran
    motor_pos_W, motor_radial : (m, 3) rotor magnet positions and the radial unit vectors
        their moments turn in (with +z), at ``gear_ratio`` times the spool angle
    dipole_A_m2 : rotor moment (0 switches the stray field off)
    earth_W : (3,) Earth field in the world
    """
    k = p_WS.shape[0]
    nm = motor_pos_W.shape[0]
    out = np.empty((k, 3))
    scale = 1e-7 * dipole_A_m2
    for i in range(k):
        px, py, pz = p_WS[i, 0], p_WS[i, 1], p_WS[i, 2]
        for c in range(3):
            px += R_WS[i, 0, c] * mag_offset_S[i, c]
            py += R_WS[i, 1, c] * mag_offset_S[i, c]
            pz += R_WS[i, 2, c] * mag_offset_S[i, c]
        bx, by, bz = earth_W[0], earth_W[1], earth_W[2]
        if scale != 0.0:
            for j in range(nm):
                a = gear_ratio * spool_rad[i, j]
                ca, sa = math.cos(a), math.sin(a)
                mx, my, mz = ca * motor_radial[j, 0], ca * motor_radial[j, 1], ca * motor_radial[j, 2] + sa
                rx, ry, rz = px - motor_pos_W[j, 0], py - motor_pos_W[j, 1], pz - motor_pos_W[j, 2]
                inv2 = 1.0 / (rx * rx + ry * ry + rz * rz)
                inv3 = math.sqrt(inv2) * inv2
                rm = 3.0 * (rx * mx + ry * my + rz * mz) * inv2
                bx += scale * inv3 * (rm * rx - mx)
                by += scale * inv3 * (rm * ry - my)
                bz += scale * inv3 * (rm * rz - mz)
        for c in range(3):
            out[i, c] = R_WS[i, 0, c] * bx + R_WS[i, 1, c] * by + R_WS[i, 2, c] * bz
    return out


@njit(cache=True)
def game_rotation_report(heading_rad, tilt_rad, q_WS):  # pragma: no cover - compiled
    """q_GS = Rz(psi) * Rot((tx, ty, 0)) * q_WS for every board, xyzw with w >= 0, (n, 4)."""
    n = q_WS.shape[0]
    out = np.empty((n, 4))
    for i in range(n):
        tx, ty = tilt_rad[i, 0], tilt_rad[i, 1]
        theta = math.sqrt(tx * tx + ty * ty)
        s = 0.5 if theta < 1e-12 else math.sin(0.5 * theta) / theta
        ax, ay, aw = s * tx, s * ty, math.cos(0.5 * theta)
        sz, cz = math.sin(0.5 * heading_rad[i]), math.cos(0.5 * heading_rad[i])
        # h = about_z * tilt: (cz ax - sz ay, cz ay + sz ax, sz aw, cz aw)
        hx, hy, hz, hw = cz * ax - sz * ay, cz * ay + sz * ax, sz * aw, cz * aw
        bx, by, bz, bw = q_WS[i, 0], q_WS[i, 1], q_WS[i, 2], q_WS[i, 3]
        x = hw * bx + hx * bw + hy * bz - hz * by
        y = hw * by - hx * bz + hy * bw + hz * bx
        z = hw * bz + hx * by - hy * bx + hz * bw
        w = hw * bw - hx * bx - hy * by - hz * bz
        sign = -1.0 if w < 0.0 else 1.0
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = sign * x, sign * y, sign * z, sign * w
    return out


@njit(cache=True)
def magnetometer_bits(soft_iron, hard_iron_T, true_S, noise_T, lsb_T):  # pragma: no cover - compiled
    """soft @ true + hard + noise, rounded to the LSB (none if lsb <= 0), (k, 3) T."""
    k = true_S.shape[0]
    out = np.empty((k, 3))
    for i in range(k):
        for r in range(3):
            v = hard_iron_T[i, r] + noise_T[i, r]
            for c in range(3):
                v += soft_iron[i, r, c] * true_S[i, c]
            out[i, r] = np.round(v / lsb_T) * lsb_T if lsb_T > 0 else v
    return out
