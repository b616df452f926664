"""The one boundary between the Python API's units and MuJoCo's.

Python side: lateral lengths µm, heights/deflections nm, time s, frequency Hz, force N.
MuJoCo side: length µm, time ms, mass µg, so force is nN, stiffness nN/µm (= 1e-3 N/m),
frequency kHz and angular frequency rad/ms. These units keep AFM geometry far above
MuJoCo's 1e-6 snapping and mjMINVAL limits (see ``docs/physics.md#units-inside-mujoco``).
"""

from __future__ import annotations

import math

#: simulated seconds per MuJoCo time unit (1 ms)
S_PER_MJ_TIME = 1e-3
#: µg per gram
UG_PER_G = 1e6
#: nm per MuJoCo length unit (1 µm)
NM_PER_UM = 1e3


def s_to_mj(t_s: float) -> float:
    """Seconds → MuJoCo time (ms).

    Parameters
    ----------
    t_s : float
        Time, s.
    """
    return t_s / S_PER_MJ_TIME


def mj_to_s(t_mj: float) -> float:
    """MuJoCo time (ms) → seconds.

    Parameters
    ----------
    t_mj : float
        Time in MuJoCo units, ms.
    """
    return t_mj * S_PER_MJ_TIME


def hz_to_rad_per_mj(f_hz: float) -> float:
    """Frequency in Hz → angular frequency in rad/ms.

    Parameters
    ----------
    f_hz : float
        Frequency, Hz.
    """
    return 2.0 * math.pi * f_hz * S_PER_MJ_TIME


def n_per_m_to_mj(k_n_per_m: float) -> float:
    """Stiffness N/m → nN/µm (1 N/m = 1e9 nN / 1e6 µm = 1e3 nN/µm).

    Parameters
    ----------
    k_n_per_m : float
        Stiffness, N/m.
    """
    return k_n_per_m * 1e3


def mj_to_n_per_m(k_mj: float) -> float:
    """Stiffness nN/µm → N/m.

    Parameters
    ----------
    k_mj : float
        Stiffness in MuJoCo units, nN/µm.
    """
    return k_mj * 1e-3


def nm_to_um(v_nm: float) -> float:
    """Length nm → µm.

    Parameters
    ----------
    v_nm : float
        Length, nm.
    """
    return v_nm / NM_PER_UM


def um_to_nm(v_um: float) -> float:
    """Length µm → nm.

    Parameters
    ----------
    v_um : float
        Length, µm.
    """
    return v_um * NM_PER_UM
