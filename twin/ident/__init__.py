"""System identification of the twin (or of any measured scanner) from input/output data.

The paper (Mahmood, Moheimani & Bhikkaji 2011, Sec. IV) drove each scanner axis with
band-limited random noise of ~0.5 Vpk, measured the FRFs with a dual-channel analyser and
fitted second-order models by frequency-domain subspace identification (McKelvey, Akçay &
Ljung 1996). This package does the same in four steps, each in its own module:

=====================  ===============================================================
excitation             :func:`random_noise`, :func:`multisine` (``twin.ident.excitation``)
FRF estimation         :func:`estimate_frf` (H1, Welch, coherence),
                       :func:`estimate_frf_periodic` (exact, for multisines)
                       (``twin.ident.frf``)
model fitting          :func:`fit_model` — subspace, then weighted nonlinear least squares;
                       returns an :class:`IdentifiedModel` (``twin.ident.fit``)
comparison             :func:`compare_models`, :func:`compare_frf`,
                       :func:`cross_coupling_db` (``twin.ident.compare``)
the twin experiment    ``twin.ident.experiment.identify_stage`` (both axes of a
                       :class:`twin.model.stage.Stage`, open loop; used by
                       ``scenarios/identify.py``)
=====================  ===============================================================

Everything works on plain arrays ``u`` (n, m), ``y`` (n, p) and ``fs_hz``, so lab records
can be fed in as well as twin runs. Example on a known model:

>>> import numpy as np, control, scipy.signal
>>> fs = 20_000.0
>>> wn = 2 * np.pi * 570.0
>>> Gd = control.c2d(control.tf([wn**2], [1, 2 * 0.0045 * wn, wn**2]), 1 / fs, "zoh")
>>> ex = multisine(fs, period_s=1.0, band_hz=(10, 2000), n_periods=2)
>>> b, a = np.squeeze(Gd.num[0][0]), np.squeeze(Gd.den[0][0])
>>> y = scipy.signal.lfilter(np.r_[0.0, b], a, ex.u_v)  # numerator in z^-1, padded
>>> frf = estimate_frf_periodic(ex.u_v, y, fs, ex.period_samples, skip_periods=1)
>>> fit = fit_model(frf, order=2)
>>> round(float(fit.f_n_hz[0]), 1), round(float(fit.zeta[0]), 4)
(570.0, 0.0045)

Choosing the resolution for a lightly damped mode: the half-power bandwidth is
``2 ζ f_n`` (5.1 Hz for x, 9.8 Hz for y). A Hann-windowed Welch estimate smears the peak
over ~1.5 bins and adds damping: measured on a 570 Hz / ζ = 0.0045 mode, +1 % at 0.5 Hz
resolution, +10 % at 2 Hz, +30 % at 4 Hz. Use ``resolution_hz <= 2 ζ f_n / 10`` or a
multisine with lines on bins (no leakage at all).
"""

from __future__ import annotations

from twin.ident.compare import (
    Deviation,
    ModelComparison,
    compare_frf,
    compare_models,
    comparison_grid,
    cross_coupling_db,
    deviation,
    modes,
)
from twin.ident.excitation import Excitation, check_band, multisine, random_noise, schroeder_phases
from twin.ident.fit import IdentifiedModel, fit_model, subspace_fit
from twin.ident.frf import FRFData, estimate_frf, estimate_frf_periodic, frf_of_model, welch_segments

__all__ = [
    "Excitation",
    "random_noise",
    "multisine",
    "schroeder_phases",
    "check_band",
    "FRFData",
    "estimate_frf",
    "estimate_frf_periodic",
    "frf_of_model",
    "welch_segments",
    "IdentifiedModel",
    "fit_model",
    "subspace_fit",
    "Deviation",
    "ModelComparison",
    "compare_models",
    "compare_frf",
    "cross_coupling_db",
    "deviation",
    "comparison_grid",
    "modes",
]
