"""Calibrate the twin to a user's stage from identification records.

:func:`calibrate` is the composition of the steps, each in its own module:

========================================  ===================================================
:mod:`twin.ident.calibration_settings`    the ``calib.`` and ``ident.`` settings
:mod:`twin.ident.record_checks`           the records sorted (dynamic, quasi-static) and
                                          refused before any fitting; their FRFs
:mod:`twin.ident.refinement`              the fit mapped onto the twin's parameters and
                                          refined in them, the coupling, the sensor noise,
                                          the hysteresis and the creep
:mod:`twin.ident.verification`            the calibrated twin replayed against the records
                                          (:func:`twin.ident.verification.verify`,
                                          :func:`twin.ident.verification.verify_loops`)
:mod:`twin.ident.calibrated_toml`         ``calibrated.toml``, a ``--config`` file
========================================  ===================================================

Here, besides the composition: the RK4 substeps that keep the twin's integrator true to the
calibrated modes (:func:`rk4_substeps`).
"""

from __future__ import annotations

import math

from twin.core.errors import ConfigError
from twin.ident.calibration_settings import CalibrationSection
from twin.ident.record_checks import check_quasi_static, check_records, checked_frfs, split_quasi_static
from twin.ident.refinement import (
    Calibration,
    calibrate_axes,
    calibrate_coupling,
    calibrate_noise,
    identify_quasi_static,
)


def calibrate(
    records, base_config=None, settings: CalibrationSection | None = None, estimate_noise: bool = True
) -> Calibration:
    """Calibrate the twin's stage configuration from one or more identification records.

    Every record is checked before any fitting (:mod:`twin.ident.record_checks`); then the axes,
    the coupling, the substeps, the hysteresis and creep and the sensor noise are found in turn
    (:mod:`twin.ident.refinement`), each with its provenance.

    Parameters
    ----------
    records : list of twin.io.records.IdentRecord
        The records: one drive at a time (one record per axis, or one axis only) or both drives
        excited at once with uncorrelated signals. An axis may be excited in one record only.
        Quasi-static records (:func:`twin.ident.record_checks.is_quasi_static_record`) among
        them give the hysteresis and the creep (:mod:`twin.ident.quasi_static`), the others the
        linear parameters.
    base_config : StageConfig, optional
        The configuration to start from (default ``StageConfig()``); what the records do not
        identify (the other axis, the sensor bandwidth, the lever, the sample) stays as it is.
    settings : CalibrationSection, optional
        Estimate, fit, check and mapping settings.
    estimate_noise : bool
        Also set ``sensor.noise_nm_rms`` from the coherence
        (:func:`twin.ident.refinement.sensor_noise_nm_rms`).

    Returns
    -------
    Calibration

    Raises
    ------
    ConfigError
        A record is refused (see :func:`twin.ident.record_checks.check_record`,
        :func:`twin.ident.record_checks.check_frf`,
        :func:`twin.ident.record_checks.check_quasi_static`), the records disagree in sample
        rate, none is dynamic, or an axis is excited in two records.
    """
    from twin.core.config import apply_overrides
    from twin.core.parameters import StageConfig

    base_config = StageConfig() if base_config is None else base_config
    settings = (settings or CalibrationSection()).validate()
    records, quasi = split_quasi_static(records, settings.calib)
    not_identified = check_quasi_static(quasi, settings.calib)
    inputs, owner = check_records(records, settings)  # every check before any fitting
    frfs = checked_frfs(records, inputs, settings)
    fs = float(f"{records[0].fs_hz:.9g}")  # a CSV's printed times leave ~1e-12 of jitter in the rate
    axes, axis_values, axis_prov = calibrate_axes(records, owner, inputs, frfs, settings, base_config)
    coupling, coupling_values, coupling_prov = calibrate_coupling(records, owner, inputs, frfs, settings.ident)
    substeps_values, substeps_prov = _substeps(axes, base_config, fs)
    overrides = {"physics.fs_hz": fs, **axis_values, **coupling_values, **substeps_values}
    prov = {
        "physics.fs_hz": f"calibrated from {records[0].source} (its sample rate)",
        **axis_prov,
        **coupling_prov,
        **substeps_prov,
    }
    config = _within_ranges(base_config, {**overrides, "sensor.noise_nm_rms": 0.0}, "the calibrated values are")
    qs_axes, qs_overrides, qs_prov = identify_quasi_static(quasi, config, settings.calib, not_identified)
    if qs_overrides:
        config = _within_ranges(config, qs_overrides, "the identified hysteresis or creep is")
        prov.update(qs_prov)
    noise = None
    if estimate_noise:
        noise, noise_values, noise_prov = calibrate_noise(records, frfs, settings.ident)
        config = apply_overrides(config, noise_values)
        prov.update(noise_prov)
    return Calibration(
        config,
        axes,
        coupling,
        noise,
        prov,
        records,
        inputs,
        frfs,
        settings,
        quasi_static_records=quasi,
        quasi_static=qs_axes,
        not_identified=not_identified,
    )


def _within_ranges(config, overrides: dict, what: str):
    """``config`` with ``overrides`` applied, refused as ``"{what} outside the twin's ranges"``."""
    from twin.core.config import apply_overrides

    try:
        return apply_overrides(config, overrides)
    except ConfigError as exc:
        raise ConfigError(f"{what} outside the twin's ranges: {exc}") from None


def _substeps(axes: dict, base_config, fs_hz: float) -> tuple[dict, dict]:
    """``physics.scanner_substeps`` for the calibrated modes (:func:`rk4_substeps`), and its provenance.

    Parameters
    ----------
    axes : dict of str to twin.ident.refinement.AxisCalibration
        The calibrated axes (none: no value).
    base_config : StageConfig
        Its substeps are the fewest kept.
    fs_hz : float
        The calibrated controller rate (Hz).

    Returns
    -------
    overrides, provenance : dict
    """
    if not axes:
        return {}, {}
    substeps = max(
        [base_config.physics.scanner_substeps] + [rk4_substeps(a.f_n_hz, a.zeta, fs_hz) for a in axes.values()]
    )
    why = (
        "chosen for the calibrated modes: RK4's numerical damping "
        "(w h)^5/144 < 1 % of zeta and its frequency error (w h)^4/120 < 1e-4 "
        "(twin.ident.calibrate.rk4_substeps)"
    )
    return {"physics.scanner_substeps": substeps}, {"physics.scanner_substeps": why}


def rk4_substeps(f_n_hz: float, zeta: float, fs_hz: float) -> int:
    """RK4 steps per controller tick that keep the scanner scene's mode true to ``f_n_hz`` and ``zeta``.

    One classical RK4 step of length h on a lightly damped mode multiplies its amplitude by
    ``|R(i w h)| = 1 - (w h)^6 / 144`` and its phase falls behind by ``(w h)^5 / 120``: a numerical
    damping ratio ``(w h)^5 / 144`` and a relative frequency error ``-(w h)^4 / 120``. The
    substeps are the fewest that keep the first below 1 % of ``zeta`` and the second below 1e-4.
    At the paper's 570 Hz and 20 kHz (w h = 0.18 rad) one step is enough (0.03 % of zeta);
    a 640 Hz mode recorded at 5 kHz (w h = 0.80 rad) needs 3, or the twin adds 0.0023 to zeta.

    Parameters
    ----------
    f_n_hz, zeta : float
        The mode (Hz, damping ratio).
    fs_hz : float
        The controller rate (Hz).
    """
    theta = 2 * math.pi * f_n_hz / fs_hz
    theta_max = min((120 * 1e-4) ** 0.25, (144 * 0.01 * zeta) ** 0.2)
    return max(1, int(math.ceil(theta / theta_max - 1e-9)))
