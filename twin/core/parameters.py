"""The physical parameters of the stage — the one place where values and provenance live.

Defaults are the values of Mahmood, Moheimani & Bhikkaji (2011) as cleaned in
``docs/paper.md``; each field states its unit and how sure the value is.
``guess`` values are reconstructions: keep them configurable and say so in results.

Units at this (Python) boundary: lateral lengths µm, heights and deflections nm, time s,
frequency Hz, voltage V. Inside MuJoCo the model runs in µm / ms / µg (force nN);
:mod:`twin.core.units` holds the conversions and is the only place that crosses that boundary.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass

from twin.core.config import param, section
from twin.core.errors import require, require_choice, require_finite_positive


@dataclass
class AxisConfig:
    """One lateral flexural mode of the tube, as seen from charge-amp voltage to sensor.

    Attributes
    ----------
    f_n_hz : float
        Natural frequency of the mode, Hz (paper Sec. IV: x ~570 Hz; the y axis has its own,
        :class:`YAxisConfig`).
    zeta : float
        Damping ratio, 1 (paper Sec. IV: x 0.004-0.0046); must be < 1.
    gain_um_per_v : float
        DC gain from input voltage to sensor output, µm/V (normalised to 0 dB).
    io_delay_us : float
        Input/output delay, µs, standing for the sensor/sampling delay of the paper's
        non-minimum-phase zeros (a reconstruction).
    """

    f_n_hz: float = param(570.0, "Hz", "paper Sec. IV: x resonance ~570 Hz (570/573/576)", "likely")
    zeta: float = param(0.0045, "1", "paper Sec. IV: x damping ratio 0.004-0.0046; GM 30.2 dB = 2*zeta*wn", "likely")
    gain_um_per_v: float = param(
        1.0, "µm/V", "paper Sec. IV: DC gain normalised to 0 dB (sensor output per input volt)", "sure"
    )
    io_delay_us: float = param(
        98.0,
        "µs",
        "chosen so ZOH (T/2) + sensor pole + this delay = -b1/b0 of the reference numerator "
        "(x: 1784/(2*pi*570)^2 = 139 µs); the paper says its NMP zeros stand for sensor/sampling delay",
        "guess",
    )

    def validate(self, name: str) -> None:
        """Raise :class:`ConfigError` when a field is out of range.

        ``f_n_hz`` must be > 0 Hz, ``zeta`` in (0, 1), ``gain_um_per_v`` finite and non-zero and
        ``io_delay_us`` in [0, 10000] µs.

        Parameters
        ----------
        name : str
            Section name the error messages use, e.g. ``"scanner.x"``.
        """
        require_finite_positive(f"{name}.f_n_hz", self.f_n_hz, "Hz")
        require_finite_positive(f"{name}.zeta", self.zeta, "(damping ratio)")
        require(self.zeta < 1.0, f"{name}.zeta must be < 1 (a lightly damped mode), got {self.zeta}")
        require(
            math.isfinite(self.gain_um_per_v) and self.gain_um_per_v != 0,
            f"{name}.gain_um_per_v must be finite and non-zero µm/V, got {self.gain_um_per_v}",
        )
        require(
            math.isfinite(self.io_delay_us) and 0 <= self.io_delay_us <= 10_000,
            f"{name}.io_delay_us must be in [0, 10000] µs, got {self.io_delay_us}",
        )


@dataclass
class YAxisConfig(AxisConfig):
    """The tube's y mode: :class:`AxisConfig` with the y axis' own values and provenance.

    Attributes
    ----------
    f_n_hz : float
        Natural frequency of the mode, Hz (paper Sec. IV: 578 Hz).
    zeta : float
        Damping ratio, 1 (paper Sec. IV: 0.008-0.0086); must be < 1.
    gain_um_per_v : float
        DC gain from input voltage to sensor output, µm/V (normalised to 0 dB).
    io_delay_us : float
        Input/output delay, µs (a reconstruction from the y numerator).
    """

    f_n_hz: float = param(578.0, "Hz", "paper Sec. IV: y resonance 578 Hz", "sure")
    zeta: float = param(0.0085, "1", "paper Sec. IV: y damping ratio 0.008-0.0086; GM 36.1 dB = 2*zeta*wn", "likely")
    gain_um_per_v: float = param(
        1.0, "µm/V", "paper Sec. IV: y DC gain normalised to 0 dB (sensor output per input volt)", "sure"
    )
    io_delay_us: float = param(
        42.0,
        "µs",
        "chosen so ZOH (T/2) + sensor pole + this delay = -b1/b0 of the reference numerator "
        "(y: 1100/(2*pi*578)^2 = 83 µs); the paper says its NMP zeros stand for sensor/sampling delay",
        "guess",
    )


@dataclass
class ZAxisConfig:
    """The tube's z extension: its first axial mode, driven by its own actuator (constant-force mode).

    Only built into the MuJoCo stage when the z loop runs (``imaging.feedback =
    "constant-force"``); in constant-height mode (the paper's) z is fixed. The values are
    estimates for a 100 µm tube (docs/physics.md#the-z-axis: the formulas and their inputs);
    the paper gives none.

    Attributes
    ----------
    f_n_hz : float
        Natural frequency of the axial (extension) mode with the sample holder, Hz.
    zeta : float
        Damping ratio of the axial mode, 1; must be < 1.
    gain_nm_per_v : float
        Static extension per drive volt, nm/V (> 0: a positive voltage lifts the sample).
    range_um : float
        Full z travel, µm; the drive saturates at ±range/2 (the actuator's ``ctrlrange``).
    mass_g : float
        Modal mass moved by the z mode, g (< half of ``scanner.mass_g``; does not change the FRF).
    """

    f_n_hz: float = param(
        8000.0,
        "Hz",
        "axial mode of a 60 mm PZT-5H tube (E 60 GPa, rho 7500 kg/m^3, 19 mm^2 wall) with a 5 g holder: "
        "sqrt(EA/L / (M + m_tube/3)) / 2 pi = 8 kHz (docs/physics.md#the-z-axis); the paper gives none",
        "guess",
    )
    zeta: float = param(
        0.01, "1", "lightly damped like the tube's lateral modes (paper Sec. IV: 0.0045-0.0085)", "guess"
    )
    gain_nm_per_v: float = param(
        33.0, "nm/V", "tube extension d31 V L / t = 274 pm/V x 60 mm / 0.5 mm (docs/physics.md#the-z-axis)", "guess"
    )
    range_um: float = param(
        10.0, "µm", "NT-MDT Z50309cl: 100 x 100 x 10 µm scanner (paper Sec. III: ~100 µm lateral)", "likely"
    )
    mass_g: float = param(
        0.25,
        "g",
        "half of the lateral half-mass (scanner.mass_g); does not change the FRF, only "
        "how far the nN tip force compresses z (1e-6 nm)",
        "guess",
    )

    def validate(self, lateral_half_mass_g: float) -> None:
        """Raise :class:`ConfigError` when a field is out of range.

        Parameters
        ----------
        lateral_half_mass_g : float
            Half of ``scanner.mass_g`` (g): the z mass must be below it.
        """
        require_finite_positive("scanner.z.f_n_hz", self.f_n_hz, "Hz")
        require_finite_positive("scanner.z.zeta", self.zeta, "(damping ratio)")
        require(self.zeta < 1.0, f"scanner.z.zeta must be < 1 (a lightly damped mode), got {self.zeta}")
        require_finite_positive("scanner.z.gain_nm_per_v", self.gain_nm_per_v, "nm/V")
        require_finite_positive("scanner.z.range_um", self.range_um, "µm")
        require_finite_positive("scanner.z.mass_g", self.mass_g, "g")
        require(
            self.mass_g < lateral_half_mass_g,
            f"scanner.z.mass_g must be < scanner.mass_g / 2 = "
            f"{lateral_half_mass_g:g} g (the z mode rides on the y axis), got {self.mass_g}",
        )

    @property
    def max_voltage_v(self) -> float:
        """The drive's limit (V): half the range over the gain."""
        return self.range_um * 1e3 / 2 / self.gain_nm_per_v


#: the x/y amplifiers (:attr:`ScannerConfig.drive`)
DRIVES = ("charge", "voltage")


@dataclass
class ScannerConfig:
    """Piezoelectric tube scanner (NT-MDT Z50309cl) driven by charge amplifiers.

    Attributes
    ----------
    x, y : AxisConfig
        The lateral modes of the x and y axes.
    z : ZAxisConfig
        The axial mode (constant-force mode only).
    coupling_db : float
        Open-loop x<->y cross-coupling (DC ratio), dB (paper Sec. IV: about -30 dB).
    mass_g : float
        Modal mass of the tube and sample holder, g (does not change the frequency response).
    range_um : float
        Lateral range of the scanner, µm (paper Sec. III: ~100 µm).
    drive : {"charge", "voltage"}
        The x/y amplifiers (paper Sec. III: charge amplifiers); sets the hysteresis loop width.
    hysteresis : bool
        Rate-independent hysteresis of the x/y piezo (:mod:`twin.model.drive`).
    hysteresis_voltage_percent : float
        Major-loop width at full range under voltage drive, % of the loop's travel.
    hysteresis_charge_fraction : float
        Charge drive's loop width as a fraction of the voltage drive's.
    hysteresis_memory_v : list
        The plays' states the drive left, ``[x_states, y_states]`` (V), from which a run's rest drive
        is reached by a monotone move; empty: the rest reached from 0 V (:mod:`twin.model.drive`).
    creep : bool
        Logarithmic creep of the x/y piezo after a change of drive.
    creep_memory_v : list
        The creep still to come at a run's start, ``[x_elements, y_elements]`` (V: each element's
        output less the drive's level there); empty: relaxed (:mod:`twin.model.drive`).
    creep_gamma_per_decade : float
        Creep per decade of time, x(t) = x0 (1 + gamma log10(t / t0)), 1.
    creep_t0_s : float
        Reference time t0 of the creep law, s.
    drift_nm_per_min : float
        Steady thermal drift rate in x-y, nm/min (0: no drift; :mod:`twin.model.drift`).
    drift_angle_deg : float
        Its direction, degrees from +x.
    drift_walk_fraction : float
        The drift's random walk: rms over one minute as a fraction of one minute's steady drift.
    drift_z_ratio : float
        Vertical drift rate as a fraction of the lateral one (+: the lever mount sinks).
    drift_sensed_fraction : float
        The part of the lateral drift inside the sensed path (the tube), 0-1; the rest moves the
        sample where no sensor looks.
    drift_seed : int
        Seed of the drift's random walk; -1 = ``sensor.seed``.
    drift_start_s : float
        The run's start on the drift's clock, s (:mod:`twin.model.drift`).
    """

    x: AxisConfig = section(AxisConfig)
    y: YAxisConfig = section(YAxisConfig)
    z: ZAxisConfig = section(ZAxisConfig)
    coupling_db: float = param(
        -30.0, "dB", "paper Sec. IV: open-loop x<->y cross-coupling about -30 dB (DC ratio)", "guess"
    )
    mass_g: float = param(
        1.0,
        "g",
        "modal mass of the tube + sample holder; afm-twin prototype, docs/physics.md#the-lever-and-the-scanner; does not change the FRF",
        "guess",
    )
    range_um: float = param(100.0, "µm", "paper Sec. III: ~100 µm lateral range; runs use ~12 %", "likely")
    drive: str = param(
        "charge",
        "-",
        "paper Sec. III: the +x and +y electrodes are driven by charge amplifiers, "
        "which cut hysteresis by more than 90 % against voltage drive",
        "sure",
    )
    hysteresis: bool = param(
        True,
        "1",
        "on: a piezo has it (paper Sec. I; Sec. III: the charge drive cuts it by more than 90 %), a "
        "Prandtl-Ishlinskii operator of the loop widths below on x and y, and of the voltage drive's on z "
        "in constant-force mode (docs/physics.md#the-piezo-drive-chain); off, with creep off and no drift: "
        "the linear tube",
        "choice",
    )
    hysteresis_voltage_percent: float = param(
        12.0,
        "%",
        "voltage-driven piezo: loop gap 10-15 % of the travel at large signal (Physik Instrumente, Piezo "
        "Tutorial, 'Hysteresis'); up to 14 % on a tube's z axis (Fleming, Rev. Sci. Instrum. 81, 103701, 2010)",
        "likely",
    )
    hysteresis_charge_fraction: float = param(
        0.05,
        "1",
        "charge drive: 14 % -> 0.65 % of the travel, a fraction 0.046 (Fleming, Rev. Sci. Instrum. 81, "
        "103701, 2010, abstract); paper Sec. III: more than 90 % less than voltage drive",
        "likely",
    )
    hysteresis_memory_v: list = param(
        [],
        "V",
        "the x and y plays' states the drive left (two lists, one per axis, of the hysteresis operator's plays): "
        "empty = the rest reached from 0 V by a monotone ramp; a twin.instrument.Microscope session carries "
        "what each run left into the next",
        "choice",
    )
    creep: bool = param(
        True,
        "1",
        "on: a piezo creeps after a change of drive (paper Sec. I; Sec. VI waits it out before the "
        "open-loop images), by the log law below (docs/physics.md#the-piezo-drive-chain); off: no creep",
        "choice",
    )
    creep_memory_v: list = param(
        [],
        "V",
        "the x and y creep elements' outputs less the drive's level at the run's rest (two lists, one per axis): "
        "the creep still to come from earlier moves; empty = relaxed (the paper waited out creep); a "
        "twin.instrument.Microscope session carries what each run and move left",
        "choice",
    )
    creep_gamma_per_decade: float = param(
        0.01,
        "1/decade",
        "x(t) = x0 (1 + gamma log10(t / t0)), gamma 0.01-0.02, about 1 % of the last motion per "
        "decade of time (Physik Instrumente, Piezo Tutorial, 'Creep', eq. 2); the same under both drives (no "
        "published factor for charge drive found)",
        "likely",
    )
    creep_t0_s: float = param(
        0.1,
        "s",
        "the creep law's reference time (Physik Instrumente, Piezo Tutorial, 'Creep', eq. 2: 0.1 s after the step)",
        "likely",
    )
    drift_nm_per_min: float = param(
        0.0,
        "nm/min",
        "0: off by default (docs/guide/piezo.md, thermal drift, says why); ambient AFMs drift by ~1-5 "
        "nm/min, thermal drift being the main error of AFMs in air (Mokaberi & Requicha, IEEE Trans. Autom. "
        "Sci. Eng. 3(3), 199, 2006); scenarios/piezo.py uses 2",
        "guess",
    )
    drift_angle_deg: float = param(30.0, "deg", "direction of the steady drift: any; not along a scan axis", "choice")
    drift_walk_fraction: float = param(
        0.3,
        "1",
        "the rate wanders (drift estimated as a random process: Mokaberi & Requicha 2006); its size is a guess",
        "guess",
    )
    drift_z_ratio: float = param(
        1.0, "1", "vertical drift of the same order as the lateral (ambient AFM, Mokaberi & Requicha 2006)", "guess"
    )
    drift_sensed_fraction: float = param(
        0.5,
        "1",
        "half in the tube (seen by its capacitive sensors), half in the sample, holder and lever mount (not seen)",
        "guess",
    )
    drift_seed: int = param(
        -1,
        "1",
        "seed of the drift's random walk; -1 = sensor.seed (a Microscope session keeps one walk while each "
        "frame draws its own sensor noise)",
        "choice",
    )
    drift_start_s: float = param(
        0.0,
        "s",
        "the run's start on the drift's clock: 0 for one run; a twin.instrument.Microscope session sets its own "
        "clock, so the drift goes on from frame to frame",
        "choice",
    )

    def validate(self) -> None:
        """Raise :class:`ConfigError` when an axis, ``coupling_db``, ``mass_g``, ``range_um`` or a drive-chain
        parameter is out of range."""
        self.x.validate("scanner.x")
        self.y.validate("scanner.y")
        require_finite_positive("scanner.mass_g", self.mass_g, "g")
        self.z.validate(self.mass_g / 2)
        require(
            math.isfinite(self.coupling_db) and -200 <= self.coupling_db <= 0,
            f"scanner.coupling_db must be in [-200, 0] dB, got {self.coupling_db}",
        )
        require_finite_positive("scanner.range_um", self.range_um, "µm")
        require_choice("scanner.drive", self.drive, DRIVES)
        require(
            math.isfinite(self.hysteresis_voltage_percent) and 0 < self.hysteresis_voltage_percent <= 40,
            f"scanner.hysteresis_voltage_percent must be in (0, 40] %, got {self.hysteresis_voltage_percent}",
        )
        require(
            math.isfinite(self.hysteresis_charge_fraction) and 0 <= self.hysteresis_charge_fraction <= 1,
            f"scanner.hysteresis_charge_fraction must be in [0, 1], got {self.hysteresis_charge_fraction}",
        )
        require(
            math.isfinite(self.creep_gamma_per_decade) and 0 <= self.creep_gamma_per_decade <= 0.1,
            f"scanner.creep_gamma_per_decade must be in [0, 0.1] per decade, got {self.creep_gamma_per_decade}",
        )
        require(
            math.isfinite(self.creep_t0_s) and 1e-3 <= self.creep_t0_s <= 10,
            f"scanner.creep_t0_s must be in [0.001, 10] s, got {self.creep_t0_s}",
        )
        require(
            math.isfinite(self.drift_nm_per_min) and 0 <= self.drift_nm_per_min <= 1000,
            f"scanner.drift_nm_per_min must be in [0, 1000] nm/min, got {self.drift_nm_per_min}",
        )
        require(
            math.isfinite(self.drift_angle_deg), f"scanner.drift_angle_deg must be finite, got {self.drift_angle_deg}"
        )
        require(
            math.isfinite(self.drift_walk_fraction) and 0 <= self.drift_walk_fraction <= 10,
            f"scanner.drift_walk_fraction must be in [0, 10], got {self.drift_walk_fraction}",
        )
        require(
            math.isfinite(self.drift_z_ratio) and -10 <= self.drift_z_ratio <= 10,
            f"scanner.drift_z_ratio must be in [-10, 10], got {self.drift_z_ratio}",
        )
        for name in ("hysteresis_memory_v", "creep_memory_v"):
            memory = getattr(self, name)
            require(
                isinstance(memory, list)
                and (
                    not memory
                    or (
                        len(memory) == 2
                        and all(isinstance(a, (list, tuple)) and len(a) == len(memory[0]) > 0 for a in memory)
                        and all(isinstance(v, (int, float)) and math.isfinite(v) for a in memory for v in a)
                    )
                ),
                f"scanner.{name} must be empty or two equal-length lists of finite voltages (x, y)",
            )
        require(
            math.isfinite(self.drift_sensed_fraction) and 0 <= self.drift_sensed_fraction <= 1,
            f"scanner.drift_sensed_fraction must be in [0, 1], got {self.drift_sensed_fraction}",
        )
        require(
            isinstance(self.drift_seed, int) and self.drift_seed >= -1,
            f"scanner.drift_seed must be an integer >= -1 (-1 = sensor.seed), got {self.drift_seed!r}",
        )
        require(
            math.isfinite(self.drift_start_s) and self.drift_start_s >= 0,
            f"scanner.drift_start_s must be >= 0 s, got {self.drift_start_s}",
        )

    @property
    def loop_width_percent(self) -> float:
        """The x/y major-loop width at full range under this drive (%; 0 without hysteresis)."""
        if not self.hysteresis:
            return 0.0
        width = self.hysteresis_voltage_percent
        return width * self.hysteresis_charge_fraction if self.drive == "charge" else width


@dataclass
class SensorConfig:
    """Capacitive x/y position sensors and the optical-lever deflection sensor.

    Attributes
    ----------
    bandwidth_hz : float
        Bandwidth of the capacitive position sensors, Hz (paper Sec. III: at its maximum).
    noise_nm_rms : float
        White noise on each position sensor, nm rms (0 = ideal).
    deflection_noise_nm_rms : float
        White noise on the deflection signal, nm rms (0 = ideal).
    seed : int
        Seed of the sensor noise generators.
    """

    bandwidth_hz: float = param(10_000.0, "Hz", "paper Sec. III: capacitive sensor bandwidth at its maximum", "guess")
    noise_nm_rms: float = param(0.0, "nm rms", "white noise on each position sensor; 0 = ideal", "choice")
    deflection_noise_nm_rms: float = param(0.0, "nm rms", "white noise on the deflection signal; 0 = ideal", "choice")
    seed: int = param(0, "1", "seed of the sensor noise generators", "choice")

    def validate(self) -> None:
        """Raise :class:`ConfigError` unless the bandwidth is > 0 Hz and the noise levels are >= 0 nm rms."""
        require_finite_positive("sensor.bandwidth_hz", self.bandwidth_hz, "Hz")
        for name in ("noise_nm_rms", "deflection_noise_nm_rms"):
            v = getattr(self, name)
            require(math.isfinite(v) and v >= 0, f"sensor.{name} must be >= 0 nm rms, got {v}")


@dataclass
class LeverConfig:
    """Contact-mode cantilever, lumped as its first flexural mode (its tip: :class:`TipConfig`).

    Attributes
    ----------
    k_n_per_m : float
        Spring constant, N/m (paper Sec. VI-B: nominal 0.2 N/m).
    f0_hz : float
        Resonance frequency of the first flexural mode, Hz (paper Sec. VI-B: nominal 13 kHz).
    zeta : float
        Damping ratio, 1 (light air damping, Q = 50; not in the paper).
    preload_nm : float
        Setpoint deflection over the grating floor at engage, nm (4 nN at 0.2 N/m).
    start_gap_nm : float
        Gap between tip and surface at t = 0, nm (0 = resting on it).
    second_mode : bool
        Add the lever's second flexural mode (a two-body chain in MuJoCo, the optical lever reading
        the tip's slope; :mod:`twin.model.lever_modes`). Off: the lumped first mode.
    f2_over_f1 : float
        The second mode's frequency over the first's, 1 (> 1).
    k2_over_k1 : float
        The second mode's modal stiffness at the tip over the first's, 1 (> 0); the static
        stiffness stays ``k_n_per_m``.
    zeta2 : float
        The second mode's damping ratio, 1.
    """

    k_n_per_m: float = param(0.2, "N/m", "paper Sec. VI-B: nominal spring constant 0.2 N/m", "sure")
    f0_hz: float = param(
        13_000.0, "Hz", "paper Sec. VI-B: nominal resonance 13 kHz (seen ringing at ~12 kHz)", "likely"
    )
    zeta: float = param(0.01, "1", "light air damping, Q = 50 (not in the paper)", "guess")
    preload_nm: float = param(
        20.0, "nm", "setpoint deflection over the grating floor at engage (not in the paper; 4 nN at 0.2 N/m)", "guess"
    )
    start_gap_nm: float = param(0.0, "nm", "gap between tip and surface at t = 0 (0 = resting on it)", "choice")
    second_mode: bool = param(
        False,
        "1",
        "off: the lumped first mode, with which the validation results are measured. "
        "On, a physics step costs 1.08x, but the lever keeps ringing in contact at 58 kHz after "
        "every edge, so every µs is stepped: the paper's 12 images take 37x "
        "(docs/physics.md#the-levers-second-mode)",
        "choice",
    )
    f2_over_f1: float = param(
        6.2669,
        "1",
        "clamped-free Euler-Bernoulli beam: (beta2 L / beta1 L)^2 = (4.6941 / "
        "1.8751)^2 (e.g. Rao, Vibration of Continuous Systems, 2007, Table 11.1)",
        "likely",
    )
    k2_over_k1: float = param(
        39.274, "1", "the same beam, tip-normalised modal masses m/4 for every mode, so k2 / k1 = (f2 / f1)^2", "likely"
    )
    zeta2: float = param(0.01, "1", "the second mode's air damping, like the first's (not in the paper)", "guess")

    #: parameters that moved, for the error that an old name gets
    RENAMED: typing.ClassVar[dict] = {"tip_radius_nm": "tip.radius_nm"}

    def validate(self) -> None:
        """Raise :class:`ConfigError` when a lever field is not positive or ``start_gap_nm`` is negative."""
        require_finite_positive("lever.k_n_per_m", self.k_n_per_m, "N/m")
        require_finite_positive("lever.f0_hz", self.f0_hz, "Hz")
        require_finite_positive("lever.zeta", self.zeta, "(damping ratio)")
        require_finite_positive("lever.preload_nm", self.preload_nm, "nm (the tip must press on the sample)")
        require(
            isinstance(self.second_mode, bool), f"lever.second_mode must be true or false, got {self.second_mode!r}"
        )
        require(
            math.isfinite(self.f2_over_f1) and 1.5 <= self.f2_over_f1 <= 20,
            f"lever.f2_over_f1 must be in [1.5, 20], got {self.f2_over_f1}",
        )
        require(
            math.isfinite(self.k2_over_k1) and 1.0 <= self.k2_over_k1 <= 400,
            f"lever.k2_over_k1 must be in [1, 400], got {self.k2_over_k1}",
        )
        require(math.isfinite(self.zeta2) and 0 < self.zeta2 < 1, f"lever.zeta2 must be in (0, 1), got {self.zeta2}")
        require(
            math.isfinite(self.start_gap_nm) and self.start_gap_nm >= 0,
            f"lever.start_gap_nm must be >= 0 nm (a negative gap puts the tip below the surface at start), "
            f"got {self.start_gap_nm}",
        )


#: tip-sample contact laws (:class:`ContactConfig`)
CONTACT_LAWS = ("soft", "hertz")


#: sourced contact-mode probes (``tip.preset``): the tip.* values each sets, with its datasheet
TIP_PRESETS: dict = {
    "csc37": {
        "values": {"shape": "cone", "radius_nm": 8.0, "cone_half_angle_deg": 20.0},
        "source": "MikroMasch HQ:CSC37 (Si, contact): tip radius 8 nm typical, full tip cone angle 40 deg "
        "(spmtips.com, HQ:CSC37 datasheet)",
    },
    "mlct": {
        "values": {
            "shape": "pyramid",
            "radius_nm": 20.0,
            "pyramid_front_deg": 15.0,
            "pyramid_back_deg": 25.0,
            "pyramid_side_deg": 17.5,
        },
        "source": "Bruker MLCT (Si3N4, contact): tip radius 20 nm nominal, front 15 +- 2.5 deg, back 25 +- 2.5 deg, "
        "side 17.5 +- 2.5 deg (brukerafmprobes.com, MLCT datasheet)",
    },
    "contr": {
        "values": {
            "shape": "pyramid",
            "radius_nm": 8.0,
            "pyramid_front_deg": 22.5,
            "pyramid_back_deg": 22.5,
            "pyramid_side_deg": 27.5,
        },
        "source": "NanoWorld Pointprobe CONTR (Si, contact): tip radius < 8 nm, half cone angle 20-25 deg along the "
        "cantilever axis, 25-30 deg from the side (nanoworld.com, CONTR datasheet; the ranges' middles)",
    },
}


@dataclass
class TipConfig:
    """The tip (``--set tip.*``; :mod:`twin.model.tips` builds it): its shape, apex, flanks, a
    second apex, and its wear.

    Attributes
    ----------
    preset : str
        A sourced probe (:data:`TIP_PRESETS`: its shape, radius and angles) or ``"none"``.
    shape : str
        ``sphere``, ``cone``, ``pyramid``, ``file`` or a registered shape
        (:func:`twin.model.tips.register_tip`).
    radius_nm : float
        Radius of the apex, nm (the sphere's radius for ``sphere``).
    cone_half_angle_deg : float
        The cone's half-angle, degrees from the vertical (``cone``).
    pyramid_front_deg, pyramid_back_deg, pyramid_side_deg : float
        Half-angles of the pyramid's faces towards the lever's free end (+x), towards the chip
        (-x) and across the lever (+-y), degrees from the vertical (``pyramid``).
    flank_height_nm : float
        How far above the apex the flanks are modelled, nm (more than the sample's relief).
    file : str
        A tip height map (``.gwy``, ``.gsf``, ``.npy``), the apex at its highest pixel (``file``).
    file_pixel_nm : float
        The pixel of a ``.npy`` tip, nm (0: the file's own size).
    double_offset_um : list of float
        (x, y) offset of a second apex from the first, µm ([0, 0]: one apex).
    double_height_nm : float
        How far the second apex lies above the first, nm.
    wear : bool
        Blunt the apex by Archard's law along the sliding distance under load
        (:mod:`twin.model.wear`).
    wear_coefficient : float
        Archard's dimensionless wear coefficient k of the tip, 1.
    wear_hardness_gpa : float
        Hardness of the worn material (the tip's oxide), GPa.
    """

    preset: str = param(
        "none", "-", "none: the shape and sizes below; else a datasheet's probe (TIP_PRESETS)", "choice"
    )
    shape: str = param(
        "sphere",
        "-",
        "sphere: the twin's historical tip, with which the validation results are measured; cone / pyramid: a "
        "sharpened Si or Si3N4 probe (docs/guide/tips.md)",
        "choice",
    )
    radius_nm: float = param(
        30.0,
        "nm",
        "sphere radius >= step height so the tip climbs the 20 nm wall (docs/physics.md#contact-at-nm-scale); "
        "datasheet apices of contact probes are 8-20 nm (TIP_PRESETS)",
        "choice",
    )
    cone_half_angle_deg: float = param(
        20.0, "deg", "a 40 deg full cone angle, as MikroMasch HQ:CSC37 (spmtips.com datasheet)", "likely"
    )
    pyramid_front_deg: float = param(15.0, "deg", "Bruker MLCT front angle 15 deg (datasheet)", "likely")
    pyramid_back_deg: float = param(25.0, "deg", "Bruker MLCT back angle 25 deg (datasheet)", "likely")
    pyramid_side_deg: float = param(17.5, "deg", "Bruker MLCT side angle 17.5 deg (datasheet)", "likely")
    flank_height_nm: float = param(
        200.0,
        "nm",
        "real flanks are microns tall (MLCT 2.5-8 um, CSC37 12-18 um); only the part that reaches the "
        "sample's relief matters, and it must exceed it",
        "choice",
    )
    file: str = param("", "-", "a tip map as Gwyddion exports tips (apex at the highest pixel)", "choice")
    file_pixel_nm: float = param(0.0, "nm", "0: the file's own pixel size (.gwy, .gsf); a .npy needs it", "choice")
    double_offset_um: list = param([0.0, 0.0], "µm", "[0, 0]: a single apex", "choice")
    double_height_nm: float = param(0.0, "nm", "the second apex level with the first", "choice")
    wear: bool = param(False, "1", "off: the tip keeps its shape (the validation results)", "choice")
    wear_coefficient: float = param(
        0.01,
        "1",
        "k = 0.009-0.014 for the amorphous oxide skin of a Si AFM tip (Chung, Lee & Kim, Ultramicroscopy 102, "
        "161, 2005); Si tips 1e-3-1e-1 (Chung & Kim, Tribol. Lett. 15, 135, 2003)",
        "likely",
    )
    wear_hardness_gpa: float = param(
        9.0,
        "GPa",
        "the tip's amorphous oxide as fused silica: ~9 GPa by nanoindentation (7.3 GPa after the indentation-size "
        "correction)",
        "likely",
    )

    def resolved(self) -> "TipConfig":
        """The section with its preset's values filled in (a copy); :class:`ConfigError` when a
        value the preset sets was also changed from its default."""
        if self.preset == "none":
            return self
        require_choice("tip.preset", self.preset, ["none", *TIP_PRESETS])
        import dataclasses

        defaults = TipConfig()
        values = TIP_PRESETS[self.preset]["values"]
        clash = [k for k in values if getattr(self, k) != getattr(defaults, k) and getattr(self, k) != values[k]]
        require(
            not clash,
            f"tip.preset = {self.preset!r} sets {', '.join('tip.' + k for k in clash)}; leave "
            f"{'it' if len(clash) == 1 else 'them'} at the default or set tip.preset = 'none'",
        )
        return dataclasses.replace(self, **values, preset="none")

    def validate(self) -> None:
        """Raise :class:`ConfigError` for an unknown preset or shape, or a size out of range."""
        require_choice("tip.preset", self.preset, ["none", *TIP_PRESETS])
        c = self.resolved()  # the shape is checked against the registry when the tip is built (twin.model.tips)
        require(isinstance(c.shape, str) and bool(c.shape), f"tip.shape must be a name, got {c.shape!r}")
        require(
            math.isfinite(c.radius_nm) and 1.0 <= c.radius_nm <= 500.0,
            f"tip.radius_nm must be in [1, 500] nm, got {c.radius_nm}",
        )
        for name in ("cone_half_angle_deg", "pyramid_front_deg", "pyramid_back_deg", "pyramid_side_deg"):
            v = getattr(c, name)
            require(math.isfinite(v) and 2.0 <= v <= 80.0, f"tip.{name} must be in [2, 80] deg, got {v}")
        require(
            math.isfinite(c.flank_height_nm) and 2 * c.radius_nm <= c.flank_height_nm <= 5000.0,
            f"tip.flank_height_nm must be in [2 tip.radius_nm = {2 * c.radius_nm:g}, 5000] nm, got {c.flank_height_nm}",
        )
        require(c.shape != "file" or bool(c.file), "tip.shape = 'file' needs tip.file (a .gwy, .gsf or .npy tip map)")
        require(
            math.isfinite(c.file_pixel_nm) and 0 <= c.file_pixel_nm <= 100.0,
            f"tip.file_pixel_nm must be in [0, 100] nm, got {c.file_pixel_nm}",
        )
        off = c.double_offset_um
        require(
            isinstance(off, (list, tuple))
            and len(off) == 2
            and all(isinstance(v, (int, float)) and math.isfinite(v) and abs(v) <= 5.0 for v in off),
            f"tip.double_offset_um must be two numbers (x, y) within +-5 µm, got {off!r}",
        )
        require(
            math.isfinite(c.double_height_nm) and 0 <= c.double_height_nm <= c.flank_height_nm,
            f"tip.double_height_nm must be in [0, tip.flank_height_nm = {c.flank_height_nm:g}] nm, got "
            f"{c.double_height_nm}",
        )
        require(isinstance(c.wear, bool), f"tip.wear must be true or false, got {c.wear!r}")
        require(
            math.isfinite(c.wear_coefficient) and 0 <= c.wear_coefficient <= 1,
            f"tip.wear_coefficient must be in [0, 1], got {c.wear_coefficient}",
        )
        require_finite_positive("tip.wear_hardness_gpa", c.wear_hardness_gpa, "GPa")


@dataclass
class ContactConfig:
    """The tip-sample contact law (``--set contact.*``; :mod:`twin.model.contact`).

    Attributes
    ----------
    law : {"soft", "hertz"}
        ``soft``: MuJoCo's soft contact with ``physics.contact_timeconst_us``, damping ratio 1 and
        MuJoCo's default impedance (the stage's calibrated default, nearly linear); ``hertz``: the
        impedance curve (solimp) shaped so that the static force follows Hertz's
        F = 4/3 E* sqrt(R) delta^1.5 over [``hertz_min_nN``, ``hertz_max_nN``].
    tip_youngs_gpa, tip_poisson : float
        Young's modulus (GPa) and Poisson ratio of the silicon tip.
    sample_youngs_gpa, sample_poisson : float
        Young's modulus (GPa) and Poisson ratio of the sample (TGQ1's SiO2 steps).
    hertz_min_nN, hertz_max_nN : float
        The force range over which the ``hertz`` law is fitted (nN).
    surface_energy_j_per_m2 : float
        gamma of the DMT adhesion, J/m^2: the tip is pulled into its contacts with the pull-off
        force 4 pi R gamma (0 = no adhesion).
    hamaker_zj : float
        Hamaker constant of the tip-sample pair across air, zJ (1e-21 J): the van der Waals
        attraction outside contact, F = A R / (6 (D + D0)^2) at gap D (0 = none); it acts where the
        tip is out of contact in a force curve or an approach (:mod:`twin.sim.force_curve`).
    vdw_cutoff_nm : float
        D0 of that law, nm: the gap at which the attraction meets the contact.
    restitution : float
        Coefficient of restitution of a tip impact, 1: 0 = critically damped (damping ratio 1);
        > 0 sets the contact's damping ratio so that a single impact of the lever, at the speed it
        reaches falling its own preload, rebounds with this ratio of speeds, measured in MuJoCo
        (:func:`twin.model.contact.calibrate_dampratio`).
    """

    law: str = param(
        "soft",
        "-",
        "soft = MuJoCo's soft contact as calibrated (physics.contact_timeconst_us, damping "
        "ratio 1); hertz = solimp shaped to Hertz's F ~ delta^1.5 (docs/physics.md#contact-mechanics)",
        "choice",
    )
    tip_youngs_gpa: float = param(
        163.0,
        "GPa",
        "Si, the isotropic (Hill) average of its stiffness tensor C11 165.7, "
        "C12 63.9, C44 79.6 GPa (Hopcroft, Nix & Kenny, J. MEMS 19, 229, 2010); 130 along "
        "<100>, 188 along <111>",
        "likely",
    )
    tip_poisson: float = param(0.22, "1", "Si, Hill average from the same tensor (0.28 along <100>)", "likely")
    sample_youngs_gpa: float = param(
        72.0,
        "GPa",
        "amorphous SiO2: fused silica 73 GPa (Spinner, J. Am. Ceram. Soc. 1962); thermal oxide ~66-75 GPa",
        "likely",
    )
    sample_poisson: float = param(0.17, "1", "amorphous SiO2 ('about 1/6', Spinner 1962)", "likely")
    hertz_min_nN: float = param(0.5, "nN", "lowest force of the Hertz fit: an eighth of the 4 nN preload", "choice")
    hertz_max_nN: float = param(
        60.0,
        "nN",
        "highest force of the Hertz fit: above what the contact carries with "
        "the adhesion of air, 31 / 35 nN at rest on the floor / top (preload + 27 nN) and "
        "~45 nN in the landings of a 90 Hz scan (17 nN of lever force, docs/guide/constant-force.md, "
        "rows, + 27 nN); MuJoCo's impedance curve follows Hertz within 15 % up to 60 nN, "
        "not to 80",
        "choice",
    )
    surface_energy_j_per_m2: float = param(
        0.072,
        "J/m^2",
        "ambient air, as the paper images (Sec. VI-B: contact mode in air): a water meniscus between "
        "the hydrophilic Si tip and SiO2, gamma_water cos(theta) with gamma_water = 0.072 J/m^2 and theta ~ 0 (27 nN "
        "at R = 30 nm); ~20 nN measured for R ~ 20 nm Si tips in air (Jones et al., Langmuir 18, 8045, 2002: gamma "
        "~ 0.08). Dry N2: SiO2 van der Waals A / (24 pi D0^2) ~ 0.03 (11 nN); 0 = no adhesion "
        "(docs/physics.md#contact-mechanics)",
        "likely",
    )
    hamaker_zj: float = param(
        63.0,
        "zJ",
        "fused quartz across vacuum/air, 6.3e-20 J (Israelachvili, Intermolecular and Surface Forces, 3rd ed. 2011, "
        "Table 13.2): the Si tip's native oxide on SiO2. Outside contact only: it pulls the lever in at the gap "
        "(A R / 3 k)^(1/3) - D0 (jump-to-contact, 1.3 nm for 0.2 N/m and 30 nm) and acts in force curves and "
        "approaches (twin.sim.force_curve); the imaging passes keep the contact law (docs/guide/instrument.md)",
        "likely",
    )
    vdw_cutoff_nm: float = param(
        0.165,
        "nm",
        "the 'universal' cutoff D0 at which the continuum van der Waals law meets contact, surface energy "
        "A / (24 pi D0^2) (Israelachvili, 3rd ed. 2011, Sec. 13.7)",
        "likely",
    )
    restitution: float = param(
        0.0,
        "1",
        "0 = critically damped: a numerical stand-in, not the physical value. Hard nano-impacts lose "
        "little (tapping mode on Si: 0.1-50 eV per tap, Garcia et al. PRL 97, 016103, 2006; Cleveland et al. APL "
        "72, 2613, 1998, against ~500 eV of the landing lever), so e ~0.95-0.99 is the physical range; 1 us steps "
        "reach at most 0.944 (with air's adhesion), 0.5 us 0.956 (but a dropped tip bounces on a top for ever), "
        "physics.contact_dt_us = 0.25 reaches it and rests, at 13.5x the cost of the default 30 Hz image "
        "(benchmarks/bench_physical_contact.py, docs/physics.md#contact-mechanics)",
        "choice",
    )

    def validate(self) -> None:
        """Raise :class:`ConfigError` for an unknown law or a material constant out of range."""
        require(self.law in CONTACT_LAWS, f"contact.law must be one of {', '.join(CONTACT_LAWS)}, got {self.law!r}")
        for name in ("tip_youngs_gpa", "sample_youngs_gpa"):
            require_finite_positive(f"contact.{name}", getattr(self, name), "GPa")
        for name in ("tip_poisson", "sample_poisson"):
            v = getattr(self, name)
            require(math.isfinite(v) and -1 < v < 0.5, f"contact.{name} must be in (-1, 0.5), got {v}")
        require(
            math.isfinite(self.surface_energy_j_per_m2) and 0 <= self.surface_energy_j_per_m2 <= 2.0,
            f"contact.surface_energy_j_per_m2 must be in [0, 2] J/m^2, got {self.surface_energy_j_per_m2}",
        )
        require(
            math.isfinite(self.hamaker_zj) and 0 <= self.hamaker_zj <= 1000,
            f"contact.hamaker_zj must be in [0, 1000] zJ, got {self.hamaker_zj}",
        )
        require(
            math.isfinite(self.vdw_cutoff_nm) and 0.05 <= self.vdw_cutoff_nm <= 1.0,
            f"contact.vdw_cutoff_nm must be in [0.05, 1] nm, got {self.vdw_cutoff_nm}",
        )
        require(
            math.isfinite(self.restitution) and 0 <= self.restitution <= 0.99,
            f"contact.restitution must be in [0, 0.99], got {self.restitution}",
        )
        require_finite_positive("contact.hertz_min_nN", self.hertz_min_nN, "nN")
        require(
            math.isfinite(self.hertz_max_nN) and self.hertz_max_nN > 2 * self.hertz_min_nN,
            f"contact.hertz_max_nN must be > 2 contact.hertz_min_nN ({2 * self.hertz_min_nN:g} nN), got "
            f"{self.hertz_max_nN}",
        )


@dataclass
class TGQ1Config:
    """TGQ1-style calibration grating: square SiO2 pillars on a flat floor (``--sample tgq1``,
    the default sample; :class:`twin.model.grating.TGQ1Grating` builds it).

    Attributes
    ----------
    period_um : float
        Grating period, µm (paper Sec. VI-B: 3 µm).
    height_nm : float
        Step height of the squares, nm (paper Sec. VI-B: 20 nm).
    duty : float
        Side of a square over the period, 1 (paper Sec. III: 1.5 µm squares on a 3 µm period).
    extent_um : float
        Half-width of the patterned area, µm (in [8, 200] µm).
    offset_x_um, offset_y_um : float
        x and y of a square's centre in the sample frame, µm.
    wall_angle_deg : float
        Angle of the sidewalls above the floor, degrees, in (0, 90]: 90 = box pillars (the
        vertical limit), less = square frustums whose side at half height is ``duty * period_um``.
    """

    period_um: float = param(3.0, "µm", "paper Sec. VI-B: TGQ1 3 µm period", "sure")
    height_nm: float = param(20.0, "nm", "paper Sec. VI-B: TGQ1 20 nm step height", "sure")
    duty: float = param(0.5, "1", "paper Sec. III: 1.5 µm squares on a 3 µm period", "sure")
    extent_um: float = param(10.5, "µm", "half-width of the patterned area (>= 8 µm required)", "choice")
    offset_x_um: float = param(0.0, "µm", "x of a square centre in the sample frame", "choice")
    offset_y_um: float = param(0.0, "µm", "y of a square centre in the sample frame", "choice")
    wall_angle_deg: float = param(
        90.0,
        "deg",
        "NT-MDT states no sidewall angle for TGQ1 (its TGG1 grating: 70 deg, Si {111} facets; dry-etched "
        "SiO2 steps 70-90 deg, wet-etched ~45 deg). A 30 nm tip on a 20 nm step never touches a wall steeper than "
        "acos(1 - h/R) = 70.5 deg (it reaches the floor first): every angle from there to 90 images as the box pillar "
        "(edge width 16.6 nm at 70 and 90 deg, measured), which MuJoCo collides exactly (sphere-box) and 13 % faster "
        "than the frustum mesh at an edge (benchmarks/bench_step_cost.py) (docs/physics.md#sloped-sidewalls)",
        "guess",
    )

    def validate(self) -> None:
        """Raise :class:`ConfigError` when the period, height, duty, extent (in [8, 200] µm) or wall angle
        (in (0, 90] deg, with a top left) is out of range."""
        require_finite_positive("sample.period_um", self.period_um, "µm")
        require_finite_positive("sample.height_nm", self.height_nm, "nm")
        require(0 < self.duty < 1, f"sample.duty must be in (0, 1), got {self.duty}")
        require(
            math.isfinite(self.extent_um) and 8.0 <= self.extent_um <= 200.0,
            f"sample.extent_um must be in [8, 200] µm, got {self.extent_um}",
        )
        a = self.wall_angle_deg
        require(math.isfinite(a) and 0 < a <= 90, f"sample.wall_angle_deg must be in (0, 90] degrees, got {a}")
        run_um = 0.0 if a == 90 else self.height_nm * 1e-3 / math.tan(math.radians(a))
        lowest = math.degrees(math.atan(self.height_nm * 1e-3 / (self.duty * self.period_um)))
        require(
            run_um < self.duty * self.period_um,
            f"sample.wall_angle_deg = {a:g} lets the walls meet below the top (each runs {run_um:.4g} µm, the side "
            f"at half height is {self.duty * self.period_um:g} µm): it must be in ({lowest:.3g}, 90] degrees",
        )
        gap_um = (1 - self.duty) * self.period_um  # between the pillars at half height
        merge = math.degrees(math.atan(self.height_nm * 1e-3 / gap_um))
        require(
            run_um < gap_um,
            f"sample.wall_angle_deg = {a:g} widens the pillars' footprints into their neighbours' (each wall runs "
            f"{run_um:.4g} µm, the gap at half height is {gap_um:.4g} µm): it must be in ({merge:.3g}, 90] degrees",
        )


@dataclass
class PhysicsConfig:
    """Sampling and integration settings.

    Attributes
    ----------
    fs_hz : float
        Controller (sampling) rate, Hz (the paper's dSPACE rate is not recoverable; ~20 kHz
        fits its figures); must be >= 4x the scanner's first resonance.
    contact_dt_us : float
        Physics time step of the lever scene (contact), µs (nm-accurate stiff contact needs dt <= 1 µs);
        the controller period must be a whole multiple of it.
    contact_timeconst_us : float
        Time constant of the contact's solref, µs (>= 2 ``contact_dt_us``).
    scanner_substeps : int
        RK4 steps per controller tick in the scanner scene (1 matches exact ZOH).
    """

    fs_hz: float = param(
        20_000.0, "Hz", "paper Sec. III: dSPACE rate not recoverable; ~20 kHz fits the figures", "guess"
    )
    contact_dt_us: float = param(
        1.0,
        "µs",
        "docs/physics.md#contact-at-nm-scale: nm-accurate stiff contact needs a ~2 µs time constant, so dt <= 1 µs",
        "choice",
    )
    contact_timeconst_us: float = param(
        2.0, "µs", "docs/physics.md#contact-at-nm-scale: contact solref time constant (>= 2 dt)", "choice"
    )
    scanner_substeps: int = param(
        1,
        "1",
        "RK4 steps per controller tick in the scanner scene (docs/physics.md#integrators: 1 matches exact ZOH)",
        "choice",
    )

    def validate(self, min_fs_hz: float) -> None:
        """Raise :class:`ConfigError` when the sampling or integration settings are inconsistent.

        ``fs_hz`` must be >= 4 ``min_fs_hz``, the controller period a whole multiple of
        ``contact_dt_us``, ``contact_timeconst_us`` >= 2 ``contact_dt_us`` and
        ``scanner_substeps`` an integer in [1, 1000].

        Parameters
        ----------
        min_fs_hz : float
            The scanner's first (lowest) resonance frequency, Hz.
        """
        require_finite_positive("physics.fs_hz", self.fs_hz, "Hz")
        require(
            self.fs_hz >= 4.0 * min_fs_hz,
            f"physics.fs_hz must be >= 4x the scanner's first resonance ({4.0 * min_fs_hz:.0f} Hz), got {self.fs_hz:g}",
        )
        require_finite_positive("physics.contact_dt_us", self.contact_dt_us, "µs")
        ratio = 1e6 / (self.fs_hz * self.contact_dt_us)
        require(
            abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1,
            f"controller period 1/physics.fs_hz = {1e6 / self.fs_hz:g} µs must be a whole multiple of "
            f"physics.contact_dt_us = {self.contact_dt_us:g} µs",
        )
        require(
            self.contact_timeconst_us >= 2 * self.contact_dt_us,
            f"physics.contact_timeconst_us must be >= 2 * contact_dt_us ({2 * self.contact_dt_us:g} µs), "
            f"got {self.contact_timeconst_us}",
        )
        require(
            isinstance(self.scanner_substeps, int) and 1 <= self.scanner_substeps <= 1000,
            f"physics.scanner_substeps must be an integer in [1, 1000], got {self.scanner_substeps!r}",
        )

    @property
    def contact_substeps(self) -> int:
        """Physics steps per controller tick in the lever scene (contact)."""
        return int(round(1e6 / (self.fs_hz * self.contact_dt_us)))


@dataclass
class StageConfig:
    """Everything the MJCF stage is built from.

    Attributes
    ----------
    scanner : ScannerConfig
        The piezoelectric tube scanner.
    sensor : SensorConfig
        The position and deflection sensors.
    lever : LeverConfig
        The cantilever.
    tip : TipConfig
        The tip: its shape, apex, flanks, a second apex, its wear.
    contact : ContactConfig
        The tip-sample contact law.
    sample : dataclass instance
        The sample's own configuration, a dataclass of the sample registry (``--sample NAME``
        picks it from :mod:`twin.model.samples`); :class:`TGQ1Config` by default.
    physics : PhysicsConfig
        Sampling and integration settings.
    """

    scanner: ScannerConfig = section(ScannerConfig)
    sensor: SensorConfig = section(SensorConfig)
    lever: LeverConfig = section(LeverConfig)
    tip: TipConfig = section(TipConfig)
    contact: ContactConfig = section(ContactConfig)
    #: the sample's own configuration: a dataclass of the sample registry (``--sample NAME`` picks
    #: it from :mod:`twin.model.samples`, ``--set sample.*`` changes it); TGQ1 by default
    sample: object = section(TGQ1Config)
    physics: PhysicsConfig = section(PhysicsConfig)

    #: sections that were renamed, for the error that an old name gets
    RENAMED: typing.ClassVar[dict] = {"grating": "sample"}

    def validate(self) -> "StageConfig":
        """Validate every section (raises :class:`ConfigError`); returns ``self``."""
        self.scanner.validate()
        self.sensor.validate()
        self.lever.validate()
        self.tip.validate()
        self.contact.validate()
        self.sample.validate()
        self.physics.validate(min(self.scanner.x.f_n_hz, self.scanner.y.f_n_hz))
        return self
