"""Figure conventions of the identification and frequency-response scenarios: Bode columns and plots.

:func:`label_bode_column` labels one axis's column of the identify and calibrate figures;
:func:`bode_png` draws the Bode plot a recording shows for an FRF
(:meth:`twin.io.rerun.recorder.Recorder.log_bode` takes it as its ``figure``).
"""

from __future__ import annotations

import numpy as np


def label_bode_column(ax_mag, ax_phase, ax_coherence) -> None:
    """Label one Bode column (magnitude in dB re 1 µm/V, phase in degrees, coherence) and its legend.

    Parameters
    ----------
    ax_mag, ax_phase, ax_coherence : matplotlib.axes.Axes
        The magnitude, phase and coherence axes of the column, top to bottom.
    """
    ax_mag.set_ylabel("magnitude (dB re 1 µm/V)")
    ax_phase.set_ylabel("phase (deg)")
    ax_coherence.set_ylabel("coherence")
    ax_coherence.set_ylim(0, 1.05)
    ax_coherence.set_xlabel("frequency (Hz)")
    ax_mag.legend(fontsize=8, loc="lower left")


def bode_png(f_hz: np.ndarray, mag_db: np.ndarray, phase_deg: np.ndarray, labels: list[str], title: str) -> bytes:
    """A Bode plot (magnitude over phase, logarithmic frequency axis) as PNG bytes.

    Parameters
    ----------
    f_hz : array (n,)
        Frequencies, Hz (positive, increasing).
    mag_db : array (n, k)
        Magnitude of each of the ``k`` series, dB.
    phase_deg : array (n, k)
        Phase of each series, deg.
    labels : list of str
        One label per series (a legend is drawn for more than one).
    title : str
        The plot's title.

    Returns
    -------
    bytes
        The PNG file's contents (110 dpi, 6 x 4.5 in before the tight crop).
    """
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(6, 4.5), dpi=110)
    for k, lab in enumerate(labels):
        a1.semilogx(f_hz, mag_db[:, k], label=lab)
        a2.semilogx(f_hz, phase_deg[:, k], label=lab)
    a1.set_ylabel("|G| (dB)")
    a1.set_title(title)
    a2.set_ylabel("phase (deg)")
    a2.set_xlabel("frequency (Hz)")
    for a in (a1, a2):
        a.grid(True, which="both", alpha=0.3)
    if len(labels) > 1:
        a1.legend()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()
