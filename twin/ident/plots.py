"""Figure conventions of the identification scenarios (identify, calibrate): one Bode column per axis."""

from __future__ import annotations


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
