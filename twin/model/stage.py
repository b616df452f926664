"""The stage: build the MJCF model from a :class:`~twin.core.parameters.StageConfig` and step it.

Two scenes share the same MJCF parts (``Stage(scene=...)``):

``"scanner"``
    ``scanner_scene.xml``: the tube's two lateral modes only, integrated with RK4 at
    ``physics.scanner_substeps`` steps per controller tick (default one). docs/physics.md#integrators:
    Euler/implicitfast respond dt/2 early to a control change (3 % on a 180 Hz spiral at
    one step per tick); RK4 with one step per tick matches an exact ZOH model to 0.01 nm.
    Contact detection is off (the scene has no tip; the pillars are only drawn). The model
    is linear, so :mod:`twin.sim.loop_solve` can solve its closed loop through its tick map.
``"lever"``
    ``stage_scene.xml``: scanner + grating + cantilever with tip-sample contact, stepped
    at ``physics.contact_dt_us`` (1 µs) with ``implicitfast``: stiff nm-scale contact needs
    a ~2 µs solref time constant and MuJoCo clamps it to >= 2 dt; at 1 µs the dt/2 lead of
    implicitfast is 0.5 µs (negligible). The ``discrete`` integrator is avoided: it adds
    numerical damping of order wh/2 (docs/physics.md#integrators).

All physical values come from the configuration and are written into the model with
MjSpec before compiling (the XML holds placeholders); :meth:`Stage.export_xml` writes
the configured model for the MuJoCo viewer.

Units at this API: µm (lateral), nm (deflection, heights), s, Hz, V.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from twin.core import units
from twin.core.errors import ConfigError, SimulationError, require, require_choice
from twin.model.lever_modes import two_mode_chain
from twin.model.contact import contact_parameters, dmt_pull_off_nN
from twin.model.drive import AxisHysteresis, DriveChain, z_hysteresis
from twin.model.samples import build_sample, height_under_tip_nm, pillars_of
from twin.core.parameters import StageConfig
from twin.model.paths import model_path
from twin.model.sensors import SensorChain
from twin.model.state_layout import StateLayout
from twin.model.tips import TIP_GEOM, SphereTip, build_tip

#: the MJCF scenes a stage is built from (module docstring)
SCENES = {"scanner": "scanner_scene.xml", "lever": "stage_scene.xml"}
#: a run has diverged once the scanner is this many times its range (scanner.range_um) away
DIVERGENCE_RANGES = 10.0
#: MJCF default class (models/common.xml) of explicit tip-surface contact pairs
PAIR_CLASS = "tip_surface"
#: noise stream (:func:`twin.model.sensors.deflection_reading_nm`'s ``stream``) of the deflection signal the z loop reads
Z_LOOP_NOISE_STREAM = 3


def held_voltages(u_v: np.ndarray, u_prev_v: np.ndarray, tick: np.ndarray, first: np.ndarray | None) -> np.ndarray:
    """The drive voltage at physics steps: ``u_v[tick]``, the zero-order hold of each tick's voltage.

    Where ``first`` is True (the first substep of a tick, :attr:`Stage.blend_first_substep`)
    the step holds the mean of the previous and the new voltage, ``0.5 (u_prev_v[tick] +
    u_v[tick])``: implicitfast responds dt/2 early to a control change, and the mean over the
    first substep cancels that lead. ``first=None`` means no blend (RK4 integrates the hold
    exactly).

    Parameters
    ----------
    u_v, u_prev_v : (n, 2) arrays
        Voltage of every tick (V) and the voltage held before it.
    tick : int array
        Tick of each physics step (any shape).
    first : bool array of ``tick``'s shape, or None
        Which steps are the first substep of their tick.

    Returns
    -------
    numpy.ndarray
        ``tick.shape + (2,)`` voltages (V).
    """
    v = u_v[tick]
    if first is not None:
        tf = tick[first]
        v[first] = zoh_blend(u_prev_v[tf], u_v[tf])
    return v


def zoh_blend(u_prev_v, u_v):
    """The voltage held during the first substep of a tick: the mean of the previous and the new
    voltage (V; scalars or arrays). :func:`held_voltages` and :meth:`Stage.tick` both use it.

    Parameters
    ----------
    u_prev_v, u_v : float or numpy.ndarray
        The voltage held before the tick and the tick's new voltage (V).
    """
    return 0.5 * (u_prev_v + u_v)


class _AcquisitionBuffer:
    """Growing float64 buffer of (t, x, y, deflection, z) rows (amortised O(1) append)."""

    def __init__(self, capacity: int = 4096):
        self.data = np.empty((capacity, 5))
        self.n = 0

    def add(self, t_s: float, xy_um, deflection_nm: float, z_nm: float) -> None:
        if self.n == len(self.data):
            self.data = np.concatenate([self.data, np.empty_like(self.data)])
        self.data[self.n] = (t_s, xy_um[0], xy_um[1], deflection_nm, z_nm)
        self.n += 1

    def arrays(self):
        a = self.data[: self.n]
        return a[:, 0].copy(), a[:, 1:3].copy(), a[:, 3].copy()

    def z_nm(self):
        return self.data[: self.n, 4].copy()


@dataclass
class OpenLoopResult:
    """Signals of an open-loop run, one row per controller tick.

    Attributes
    ----------
    t_s : ndarray, shape (n,)
        Tick times (s).
    u_v : ndarray, shape (n, 2)
        Voltages applied from each tick to the next (V).
    sensor_um : ndarray, shape (n, 2)
        Position the controller reads at each tick (µm).
    true_um : ndarray, shape (n, 2)
        True scanner displacement at each tick (µm).
    deflection_nm : ndarray, shape (n,)
        Lever deflection at each tick (nm), NaN for the scanner scene.
    complete : bool
        False when the run stopped early (see ``message``).
    message : str
        Why the run stopped early (the scanner diverged or became non-finite, and when);
        empty for a complete run.
    """

    t_s: np.ndarray
    u_v: np.ndarray
    sensor_um: np.ndarray
    true_um: np.ndarray
    deflection_nm: np.ndarray
    complete: bool = True
    message: str = ""


class Stage:
    """The simulated AFM stage.

    Parameters
    ----------
    config : StageConfig, optional
        Validated on construction (errors raised before anything is stepped).
    scene : {"scanner", "lever"}
        Which MJCF scene to build (module docstring): the scanner alone, or with the
        cantilever, tip and sample in contact.
    scene_file : str, optional
        Override the scene's file (a name in ``models/`` or an absolute path).
    z_axis : bool
        Build the tube's z mode (``scanner.z``: joint ``scan_z``, motor ``u_z``, sensor ``true_z``)
        for constant-force mode; ``scene="lever"`` only. Without it (the default, constant height) z
        is fixed and the model is the lateral-only stage. :meth:`set_z_loop` closes its loop.
    """

    def __init__(
        self,
        config: StageConfig | None = None,
        scene: str = "scanner",
        scene_file: str | None = None,
        z_axis: bool = False,
    ):
        require_choice("scene", scene, tuple(SCENES))
        self.config = (config or StageConfig()).validate()
        #: the MJCF scene: "scanner" or "lever" (:data:`SCENES`)
        self.scene = scene
        if z_axis and scene != "lever":
            raise ConfigError(
                "the z axis (constant-force mode) needs scene='lever': the tip and the lever close its loop"
            )
        #: whether the tube's z mode is a degree of freedom (constant-force mode; see :meth:`set_z_loop`)
        self.z_axis = bool(z_axis)
        self.z_loop = None
        self.sample = build_sample(self.config)
        #: the tip (:mod:`twin.model.tips`: its profile, reach and MuJoCo geoms)
        self.tip = build_tip(self.config.tip)
        self.scene_path = model_path(scene_file or SCENES[scene])
        self.spec = mujoco.MjSpec.from_file(str(self.scene_path))
        self._configure(self.spec)
        try:
            self.model = self.spec.compile()
        except ValueError as exc:
            raise ConfigError(f"MuJoCo could not compile {self.scene_path.name}: {exc}") from None
        self.data = mujoco.MjData(self.model)
        self._ids()
        self.sensors = SensorChain(self.config)
        #: the x/y drive chain (hysteresis, creep, the tube's drift) between the controller's voltage
        #: and the actuator (twin.model.drive)
        K, B = self._static_map()
        self.drive = DriveChain.from_config(self.config, self.fs_hz, v_per_um=np.linalg.solve(B, K))
        #: the z drive's hysteresis operator (constant-force mode; twin.model.drive.z_hysteresis), or None
        self.z_hysteresis = z_hysteresis(self.config) if self.z_axis else None
        #: the z hysteresis tick by tick from the rest (:class:`twin.model.drive.AxisHysteresis`), or None
        self.z_drive = None
        self.set_acquisition(None)
        self.reset()

    # -- model construction -------------------------------------------------------------
    @property
    def fs_hz(self) -> float:
        """Controller tick rate (Hz), ``physics.fs_hz``."""
        return self.config.physics.fs_hz

    @property
    def substeps(self) -> int:
        """Physics steps per controller tick."""
        if self.has_lever:
            return self.config.physics.contact_substeps
        return self.config.physics.scanner_substeps

    @property
    def blend_first_substep(self) -> bool:
        """Whether the first physics step of a tick holds the mean of old and new voltage.

        True for the lever scene (implicitfast with many substeps per tick): a
        semi-implicit Euler step reacts to a control change as if it came dt/2 early;
        averaging over the first substep makes the integration of the zero-order hold
        second-order accurate (measured: 3.9 nm -> 0.5 nm against RK4 on a 2 µm, 90 Hz
        drive). RK4 (the scanner scene) integrates the ZOH exactly and needs no blend.
        """
        return self.has_lever and self.substeps > 1

    @property
    def divergence_limit_um(self) -> float:
        """|position| (µm) beyond which a run has diverged: :data:`DIVERGENCE_RANGES` x the range."""
        return DIVERGENCE_RANGES * self.config.scanner.range_um

    @property
    def pillars(self):
        """The sample's :class:`twin.model.grating.PillarLattice` (None for a sample without one)."""
        return pillars_of(self.sample)

    def require_pillars(self, what: str):
        """:attr:`pillars`, or :class:`ConfigError` naming ``what`` needs them and what to use instead.

        Parameters
        ----------
        what : str
            The method that needs a sample of square pillars, e.g. ``"the event-driven lever pass"``.
        """
        if self.pillars is None:
            raise ConfigError(
                f"{what} needs a sample of square pillars on a flat floor (sample.pillars); sample "
                f'{self.sample.name!r} has none: use imaging.lever_stepping = "dense" (or "auto")'
            )
        return self.pillars

    @property
    def pull_off_dmt_nN(self) -> float:
        """DMT pull-off force 4 pi R gamma (nN) of the tip's apex (``tip.radius_nm``,
        ``contact.surface_energy_j_per_m2``); 0 without adhesion."""
        return dmt_pull_off_nN(self.tip.apex_radius_nm, self.config.contact.surface_energy_j_per_m2)

    @property
    def has_lever(self) -> bool:
        """Whether the model has the cantilever (``scene="lever"``)."""
        return self.scene == "lever"

    def _configure(self, spec: mujoco.MjSpec) -> None:
        """Write the configured physics into ``spec`` before it is compiled (the XML holds placeholders)."""
        self._configure_integrator(spec)
        half_mass_ug = self.config.scanner.mass_g * units.UG_PER_G / 2
        self._configure_scanner_modes(spec, half_mass_ug)
        self._configure_drive_tendons(spec)
        self._configure_sample(spec)
        if self.has_lever:
            self._configure_lever(spec)
        self._configure_contact_softness(spec)

    def _configure_integrator(self, spec: mujoco.MjSpec) -> None:
        """Time step and integrator of the scene (module docstring); contact detection off without a tip."""
        cfg = self.config
        tick_ms = units.s_to_mj(1.0 / cfg.physics.fs_hz)
        if self.has_lever:
            spec.option.timestep = cfg.physics.contact_dt_us * 1e-3
            spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        else:
            spec.option.timestep = tick_ms / cfg.physics.scanner_substeps
            spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
            # no tip in this scene: the 49 pillar geoms can touch nothing, but the collision
            # pipeline would still run at every RK4 step; off, the trajectory is the same bit for
            # bit (benchmarks/bench_step_cost.py times the scanner tier with and without it)
            spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)

    def _configure_scanner_modes(self, spec: mujoco.MjSpec, half_mass_ug: float) -> None:
        """The scanner's masses (and z mode), and each lateral slide's stiffness and damping from its
        resonance (``scanner.{x,y}.f_n_hz``, ``zeta``); sets :attr:`joint_stiffness`."""
        sc = self.config.scanner
        spec.body("scanner_x").mass = half_mass_ug
        spec.body("scanner_y").mass = half_mass_ug
        self._configure_z(spec, half_mass_ug)
        # mass carried by each slide joint (orthogonal slides in series: diagonal mass matrix)
        m_joint = {"x": 2 * half_mass_ug, "y": half_mass_ug}
        self.joint_stiffness = {}
        for ax, axis_cfg in (("x", sc.x), ("y", sc.y)):
            wn = units.hz_to_rad_per_mj(axis_cfg.f_n_hz)
            k = m_joint[ax] * wn**2
            c = 2 * axis_cfg.zeta * m_joint[ax] * wn
            j = spec.joint(f"scan_{ax}")
            j.stiffness = [k, 0.0, 0.0]
            j.damping = [c, 0.0, 0.0]
            self.joint_stiffness[ax] = k

    def _configure_drive_tendons(self, spec: mujoco.MjSpec) -> None:
        """Each motor's gear (``gain_um_per_v`` at DC) and its fixed tendon with the cross-coupling
        (``scanner.coupling_db``); sets ``_tendon_coef``."""
        sc = self.config.scanner
        rho = 10.0 ** (sc.coupling_db / 20.0)
        kx, ky = self.joint_stiffness["x"], self.joint_stiffness["y"]
        gear = {"x": kx * sc.x.gain_um_per_v, "y": ky * sc.y.gain_um_per_v}
        # coupling: y/u_x = rho * gain_x at DC  =>  coef = rho * gain_x * ky / gear_x = rho * ky / kx
        coef = {"x": rho * ky / kx, "y": rho * kx / ky}
        for ax in ("x", "y"):
            spec.actuator(f"u_{ax}").gear = [gear[ax], 0, 0, 0, 0, 0]
            # the fixed tendon's wrap coefficients are read-only in MjSpec: rebuild it
            other = "y" if ax == "x" else "x"
            spec.delete(spec.tendon(f"drive_{ax}"))
            t = spec.add_tendon(name=f"drive_{ax}")
            t.wrap_joint(f"scan_{ax}", 1.0)
            t.wrap_joint(f"scan_{other}", coef[ax])
        self._tendon_coef = coef

    def _configure_sample(self, spec: mujoco.MjSpec) -> None:
        """The sample's geoms on the sample body (the sample registry, twin.model.samples), over the floor;
        sets :attr:`sample_geoms`."""
        body = spec.body("sample")
        sub = spec.geom("substrate")
        ext = self.sample.extent_um + 1.0
        sub.size = [ext, ext, 0.5]
        sub.pos = [0.0, 0.0, -0.5 - getattr(self.sample, "substrate_depth_nm", 0.0) * 1e-3]  # its top: the floor
        probe = getattr(self.sample, "probe_radius_nm", None)
        #: the radius (nm) of the probe colliding in the tip's place with the sample dilated by the rest
        #: of the tip (a height map's ``sample.collision = "probe"``); None: the tip's geoms collide
        self.probe_radius_nm = probe(self.tip) if callable(probe) and self.has_lever else None
        if self.probe_radius_nm is not None:
            self.sample.add_assets(spec, dilation_nm=self.tip.opened(self.probe_radius_nm))
        elif callable(getattr(self.sample, "add_assets", None)):  # e.g. a height map's hfield
            self.sample.add_assets(spec)
        #: names of the sample's geoms (the substrate, the floor, is the stage's own)
        self.sample_geoms = list(self.sample.add_to_spec(body, spec.find_default("sample_surface")))

    def _configure_lever(self, spec: mujoco.MjSpec) -> None:
        """The cantilever (``lever.*``): its mass, spring and damping, the tip, the head's preload, the
        second mode when configured and the DMT adhesion."""
        lv = self.config.lever
        k = units.n_per_m_to_mj(lv.k_n_per_m)
        w0 = units.hz_to_rad_per_mj(lv.f0_hz)
        m = k / w0**2
        lever = spec.body("lever")
        lever.mass = m
        j = spec.joint("deflection")
        j.stiffness = [k, 0.0, 0.0]
        j.damping = [2 * lv.zeta * math.sqrt(k * m), 0.0, 0.0]
        # undeflected apex at -preload above the floor: the preload is the deflection
        # over the floor at engage (constant height: the head never moves in z)
        spec.body("head").pos = [0, 0, -lv.preload_nm * 1e-3]
        self.lever_mass_ug = m
        self.lever_stiffness = k
        self.lever_chain = None
        self.lever_static_split = np.ones(1)
        self.lever_readout = np.ones(1)
        spec.delete(spec.geom(TIP_GEOM))  # the tip's own geoms replace the scene's placeholder sphere
        if lv.second_mode:
            self._configure_second_mode(spec, k, w0)
        # the tip's geoms, the apex at the carrying body's origin; a probe rests on the dilated sample
        # where the tip's apex would rest
        tip = self.tip if self.probe_radius_nm is None else SphereTip(self.probe_radius_nm)
        carrier = spec.body("lever_tip") if lv.second_mode else spec.body("lever")
        #: names of the tip's geoms (the apex sphere :data:`twin.model.tips.TIP_GEOM` first)
        self.tip_geoms = tip.add_to_spec(spec, carrier, spec.find_default("tip"))
        # DMT adhesion: the pull-off force 4 pi R gamma as the adhesion actuator's constant bias
        # (nN = 4 pi R[nm] gamma[J/m^2]); zero force without adhesion
        adh = spec.actuator("tip_adhesion")
        adh.gainprm = [0.0] * 10
        adh.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        adh.biasprm = [self.pull_off_dmt_nN] + [0.0] * 9

    def _configure_contact_softness(self, spec: mujoco.MjSpec) -> None:
        """Contact softness of every contacting geom and of the explicit pairs' default class."""
        # defaults are copied at creation, so the geoms already parsed from the XML are set one by
        # one, and the pairs' default class, from which twin.sim.lever.passes creates tip-surface pairs
        # contact.law: the soft law's solref, or the Hertz law's solref and solimp (twin.model.contact)
        cfg = self.config
        solref, solimp = [cfg.physics.contact_timeconst_us * 1e-3, 1.0], None
        if self.has_lever:
            solref, solimp = contact_parameters(
                cfg, cfg.physics.contact_dt_us * 1e-3, self.lever_mass_ug, self.tip.apex_radius_nm
            )
            zeta = restitution_dampratio(cfg)  # tau x zeta kept: the same reference spring, less damping
            solref = [solref[0] * solref[1] / zeta, zeta]
        for g in spec.geoms:
            if g.contype or g.conaffinity:
                g.solref = solref
                if solimp is not None:
                    g.solimp = solimp
        pair = spec.find_default(PAIR_CLASS).pair
        pair.solref = solref
        if solimp is not None:
            pair.solimp = solimp

    def _configure_second_mode(self, spec: mujoco.MjSpec, k: float, w0: float) -> None:
        """The lever's second flexural mode (``lever.second_mode``): the two-body chain of
        :mod:`twin.model.lever_modes` (body ``lever_tip`` on joint ``deflection2`` carries the tip),
        the calibration force moved to a site at the tip, and the optical lever's weights."""
        lv = self.config.lever
        ch = two_mode_chain(k, w0, lv.zeta, lv.f2_over_f1, lv.k2_over_k1, lv.zeta2)
        lever = spec.body("lever")
        lever.mass = ch.m_a
        j = spec.joint("deflection")
        j.stiffness = [ch.k_a, 0.0, 0.0]
        j.damping = [ch.c_a, 0.0, 0.0]
        tip_body = lever.add_body(name="lever_tip")
        tip_body.mass = ch.m_b
        tip_body.inertia = [1e-6, 1e-6, 1e-6]
        j2 = tip_body.add_joint(name="deflection2", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1])
        j2.stiffness = [ch.k_b, 0.0, 0.0]
        j2.damping = [ch.c_b, 0.0, 0.0]
        tip_body.add_site(name="tip_site")
        # a force at the tip acts on both joints: the calibration motor pushes the tip's site
        act = spec.actuator("lever_force")
        act.trntype = mujoco.mjtTrn.mjTRN_SITE
        act.target = "tip_site"
        act.gear = [0, 0, 1, 0, 0, 0]
        spec.actuator("tip_adhesion").target = "lever_tip"
        spec.delete(spec.sensor("deflection"))  # q1 alone is not the deflection: Stage.deflection_nm reads it
        self.lever_chain = ch
        self.lever_mass_ug = ch.m_b  # the mass the tip's contact holds: 1 / (J M^-1 J^T) of the chain
        self.lever_static_split = ch.static_split
        self.lever_readout = ch.readout

    def _configure_z(self, spec: mujoco.MjSpec, half_mass_ug: float) -> None:
        """The z mode (``scanner.z``) when :attr:`z_axis`; otherwise the joint, its motor and its
        sensor are deleted and the body is massless (z fixed: the lateral-only stage)."""
        body_z = spec.body("scanner_z")
        if not self.z_axis:
            for item in (spec.actuator("u_z"), spec.sensor("true_z"), spec.joint("scan_z")):
                spec.delete(item)
            body_z.mass = 0.0
            body_z.inertia = [0.0, 0.0, 0.0]
            return
        zc = self.config.scanner.z
        m_z = zc.mass_g * units.UG_PER_G
        spec.body("scanner_y").mass = half_mass_ug - m_z  # scanner_y + scanner_z = the same half mass
        body_z.mass = m_z
        wz = units.hz_to_rad_per_mj(zc.f_n_hz)
        k = m_z * wz**2
        j = spec.joint("scan_z")
        j.stiffness = [k, 0.0, 0.0]
        j.damping = [2 * zc.zeta * m_z * wz, 0.0, 0.0]
        act = spec.actuator("u_z")
        act.gear = [k * zc.gain_nm_per_v * 1e-3, 0, 0, 0, 0, 0]  # nN per V: k (nN/µm) x gain (µm/V)
        act.ctrlrange = [-zc.max_voltage_v, zc.max_voltage_v]
        self.z_stiffness = k

    def _ids(self) -> None:
        m = self.model
        # addresses by name (MuJoCo's named access), never counted by hand
        self.qadr = {ax: int(m.joint(f"scan_{ax}").qposadr[0]) for ax in "xy"}
        self.dadr = {ax: int(m.joint(f"scan_{ax}").dofadr[0]) for ax in "xy"}
        self.act = [int(m.actuator(f"u_{ax}").id) for ax in "xy"]
        # columns of the scanner (and lever) coordinates in rollout state rows
        self.layout = StateLayout(m)
        self.state_spec = self.layout.signature
        self.state_q = {ax: self.layout.qpos(f"scan_{ax}") for ax in "xy"}
        self.state_v = {ax: self.layout.qvel(f"scan_{ax}") for ax in "xy"}
        if self.has_lever:
            lever = m.joint("deflection")
            self.lever_qadr = int(lever.qposadr[0])
            self.lever_dadr = int(lever.dofadr[0])
            self.lever_act = int(m.actuator("lever_force").id)
            self.head_z_um = float(m.body("head").pos[2])
            # every lever joint (the second mode's too): the tip's deflection is their sum
            names = ["deflection"] + (["deflection2"] if self.lever_chain is not None else [])
            self.lever_qadrs = np.array([int(m.joint(n).qposadr[0]) for n in names])
            self.lever_dadrs = np.array([int(m.joint(n).dofadr[0]) for n in names])
            self.lever_state_q = np.array([self.layout.qpos(n) for n in names])
            self.lever_state_v = np.array([self.layout.qvel(n) for n in names])
        if self.z_axis:
            jz = m.joint("scan_z")
            self.qadr["z"] = int(jz.qposadr[0])
            self.dadr["z"] = int(jz.dofadr[0])
            self.z_act = int(m.actuator("u_z").id)
            self.state_q["z"] = self.layout.qpos("scan_z")
            self.state_v["z"] = self.layout.qvel("scan_z")

    def use_model(self, spec: mujoco.MjSpec, model: mujoco.MjModel | None = None) -> None:
        """Step a variant of this stage's model from now on (same joints and actuators).

        Parameters
        ----------
        spec : mujoco.MjSpec
            The variant's spec (e.g. a copy of :attr:`spec` with geoms removed or pairs added).
        model : mujoco.MjModel, optional
            ``spec`` compiled, possibly with options changed after compiling; compiled here
            when not given.

        The addresses are looked up again by name, the acquisition is reset to the controller
        rate and the stage is reset to rest at the origin.
        """
        self.spec = spec
        self.model = spec.compile() if model is None else model
        self.data = mujoco.MjData(self.model)
        self._ids()
        self.set_acquisition(None)
        self.reset()

    def export_xml(self, path) -> None:
        """Write the configured model as MJCF (open it in the MuJoCo viewer); MuJoCo's XML
        writer keeps 6 significant digits.

        Parameters
        ----------
        path : path-like
            Output file, written atomically; missing parent folders are created.
        """
        from twin.io.atomic import atomic_write_bytes

        atomic_write_bytes(path, self.spec.to_xml().encode())

    # -- state ------------------------------------------------------------------------------
    def _static_map(self) -> tuple[np.ndarray, np.ndarray]:
        """(K, B) of the static balance K q = B u: joint stiffness (nN/µm) and the force per
        volt of each actuator on each joint, coupling included."""
        sc = self.config.scanner
        kx, ky = self.joint_stiffness["x"], self.joint_stiffness["y"]
        gx, gy = kx * sc.x.gain_um_per_v, ky * sc.y.gain_um_per_v
        B = np.array([[gx, self._tendon_coef["y"] * gy], [self._tendon_coef["x"] * gx, gy]])
        return np.diag([kx, ky]), B

    def static_voltage(self, xy_um) -> np.ndarray:
        """Voltages (V) that hold the scanner statically at ``xy_um`` (coupling included).

        Parameters
        ----------
        xy_um : array_like, shape (2,)
            Static scanner position (µm).
        """
        K, B = self._static_map()
        return np.linalg.solve(B, K @ np.asarray(xy_um, dtype=float).reshape(2))

    def reset(self, start_xy_um=(0.0, 0.0)) -> np.ndarray:
        """Put the scanner at rest at ``start_xy_um`` (held by the static voltage), the tip
        resting on the surface (plus ``lever.start_gap_nm``); return the first sensor reading.

        Parameters
        ----------
        start_xy_um : array_like, shape (2,)
            Rest position of the scanner (µm); with a lever it must lie on the sample.

        Raises
        ------
        ConfigError
            With a lever, ``start_xy_um`` is outside the sample.
        """
        start = np.asarray(start_xy_um, dtype=float).reshape(2)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self.z_drive = None
        d.qpos[self.qadr["x"]] = start[0]
        d.qpos[self.qadr["y"]] = start[1]
        u0 = self.static_voltage(start)
        d.ctrl[self.act[0]], d.ctrl[self.act[1]] = u0
        if self.has_lever:
            lim = self.sample.extent_um - self.tip.apex_radius_nm * 1e-3
            if np.any(np.abs(start) > lim):
                raise ConfigError(f"start position {start.tolist()} µm is outside the sample (±{lim:.3f} µm)")
            h_nm = float(height_under_tip_nm(self.sample, start[0], start[1], self.tip))
            apex_um = (h_nm + self.config.lever.start_gap_nm) * 1e-3
            if self.z_axis:  # with the z loop: the sample lifted so that the deflection starts at its set-point
                z0_nm = 0.0 if self.z_loop is None else self.z_setpoint_nm - self.config.lever.preload_nm - h_nm
                d.qpos[self.qadr["z"]] = z0_nm * 1e-3
                self.u_z_hold = z0_nm / self.config.scanner.z.gain_nm_per_v
                d.ctrl[self.z_act] = self.u_z_hold
                if self.z_hysteresis is not None:
                    self.z_drive = AxisHysteresis(self.z_hysteresis, self.u_z_hold)
                apex_um += z0_nm * 1e-3
                if self.z_loop is not None:
                    self.z_loop.reset_steady(self.u_z_hold)
                    self._z_noise = self._z_noise_rng()
            self.set_tip_deflection(d, apex_um - self.head_z_um)
        mujoco.mj_forward(m, d)
        self.t_s = 0.0
        self.tick_index = 0
        self.u_hold = u0.copy()
        #: the drive chain tick by tick from this rest state (None: the chain is linear, v = u)
        self.drive_stepper = None if self.drive.identity else self.drive.stepper(u0)
        self._steps_done = 0
        self._acq = _AcquisitionBuffer()
        self._acq.add(0.0, self.true_position_um(), self.deflection_nm(), self.z_nm())
        self.last_reading = self.sensors.reset(start)
        return self.last_reading

    # -- acquisition (image data at its own rate) -------------------------------------------
    def set_acquisition(self, sample_hz: float | None) -> None:
        """Record true position and deflection every 1/sample_hz s during :meth:`tick`.

        ``None`` or the controller rate samples once per tick. Only the lever scene can
        sample between ticks (its physics step is 1 µs); the rate must divide the physics
        rate exactly. Call before :meth:`reset` (which clears the buffer).

        Parameters
        ----------
        sample_hz : float or None
            Acquisition rate (Hz), dividing the physics rate; ``None`` for the controller rate.

        Raises
        ------
        ConfigError
            ``sample_hz`` does not divide the physics rate of the scene.
        """
        fs = self.fs_hz
        sample_hz = fs if sample_hz is None else float(sample_hz)
        dt_s = units.mj_to_s(self.model.opt.timestep)
        steps = 1.0 / (sample_hz * dt_s)
        require(
            math.isfinite(sample_hz) and sample_hz > 0 and abs(steps - round(steps)) <= 1e-6 and round(steps) >= 1,
            f"sample_hz must divide the physics rate {1 / dt_s:g} Hz of the {self.scene} scene exactly "
            f"(e.g. {fs:g}, {2 * fs:g}, {5 * fs:g}), got {sample_hz:g}",
        )
        self.acq_steps = int(round(steps))
        self.sample_hz = sample_hz

    def acquired(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t_s, true_um (m, 2), deflection_nm (m,))`` sampled at ``sample_hz`` so far."""
        return self._acq.arrays()

    def acquired_z_nm(self) -> np.ndarray:
        """The z extension (nm) at the samples of :meth:`acquired` (NaN without :attr:`z_axis`)."""
        return self._acq.z_nm()

    def z_nm(self) -> float:
        """The z extension (nm) now, + = sample lifted towards the tip; NaN without :attr:`z_axis`."""
        if not self.z_axis:
            return float("nan")
        return float(self.data.qpos[self.qadr["z"]]) * 1e3

    #: the z loop's deflection set-point (nm); :meth:`set_z_loop` sets it
    z_setpoint_nm = float("nan")
    #: the deflection noise (nm) the z loop reads at each tick index, or None: drawn tick by tick from
    #: ``sensor.seed`` (stream :data:`Z_LOOP_NOISE_STREAM`; the same values as an array of draws)
    z_noise_nm = None

    def _z_noise_rng(self) -> np.random.Generator:
        return np.random.default_rng([self.config.sensor.seed, Z_LOOP_NOISE_STREAM])

    def z_loop_noise_nm(self, n_ticks: int) -> np.ndarray:
        """The deflection noise (nm) the z loop reads at ticks 0 .. n_ticks - 1 after a reset: the same
        values it draws tick by tick (zeros without ``sensor.deflection_noise_nm_rms``).

        Parameters
        ----------
        n_ticks : int
            Ticks.
        """
        rms = self.config.sensor.deflection_noise_nm_rms
        return self._z_noise_rng().normal(0.0, rms, n_ticks) if rms > 0 else np.zeros(n_ticks)

    def set_z_loop(self, controller, setpoint_nm: float) -> None:
        """Close the z loop (constant-force mode): at every tick, before the physics steps,
        ``controller.step(error_nm)`` maps the deflection error (reading − ``setpoint_nm``, nm) to
        the z drive (V), held over the tick (with the ZOH blend of the first substep, as x and y).

        Parameters
        ----------
        controller : object
            ``reset_steady(u_hold_v)`` (start at rest holding that voltage) and
            ``step(error_nm) -> voltage_v``; :class:`controllers.z_loop.ZController` or a user z controller (``z.controller``).
        setpoint_nm : float
            Deflection set-point (nm); the stage is reset so that the lever starts at it.
        """
        if not self.z_axis:
            raise ConfigError("the z loop needs a stage built with z_axis=True")
        self.z_loop = controller
        self.z_setpoint_nm = float(setpoint_nm)
        self.reset()

    def true_position_um(self) -> np.ndarray:
        """True scanner displacement ``[x, y]`` (µm) now (the joint positions)."""
        return np.array([self.data.qpos[self.qadr["x"]], self.data.qpos[self.qadr["y"]]])

    def deflection_nm(self) -> float:
        """Lever deflection (nm) as the optical lever reads it, positive = bent up by the sample;
        NaN without a lever. With one mode it is the tip's deflection; with ``lever.second_mode``
        the calibrated slope reading (:mod:`twin.model.lever_modes`), equal to the tip's deflection
        under a static load."""
        if not self.has_lever:
            return float("nan")
        return float(self.data.qpos[self.lever_qadrs] @ self.lever_readout) * 1e3

    def tip_deflection_um(self, qpos: np.ndarray) -> float:
        """The tip's deflection (µm) in a ``qpos`` vector: the sum of the lever's joints.

        Parameters
        ----------
        qpos : ndarray
            MuJoCo's ``qpos`` of this stage's model.
        """
        return float(np.sum(np.asarray(qpos)[self.lever_qadrs]))

    def tip_velocity_um_ms(self, qvel: np.ndarray) -> float:
        """The tip's vertical velocity (µm/ms) in a ``qvel`` vector: the sum over the lever's joints.

        Parameters
        ----------
        qvel : ndarray
            MuJoCo's ``qvel`` of this stage's model.
        """
        return float(np.sum(np.asarray(qvel)[self.lever_dadrs]))

    def set_tip_deflection(self, data: mujoco.MjData, deflection_um: float, velocity_um_ms: float = 0.0) -> None:
        """Put the lever at a tip deflection (µm), split over its joints as a static tip load
        bends them, with the tip moving at ``velocity_um_ms`` (split alike).

        Parameters
        ----------
        data : mujoco.MjData
            Data of this stage's model.
        deflection_um : float
            The tip's deflection (µm).
        velocity_um_ms : float
            The tip's vertical velocity (µm/ms).
        """
        data.qpos[self.lever_qadrs] = self.lever_static_split * deflection_um
        data.qvel[self.lever_dadrs] = self.lever_static_split * velocity_um_ms

    def deflection_from_states_nm(self, states: np.ndarray) -> np.ndarray:
        """The optical lever's reading (nm, :meth:`deflection_nm`) of rollout state rows (..., nstate).

        Parameters
        ----------
        states : ndarray
            Rows in this stage's state layout (:attr:`state_spec`).
        """
        return (np.asarray(states)[..., self.lever_state_q] @ self.lever_readout) * 1e3

    def tip_deflection_from_states_um(self, states: np.ndarray) -> np.ndarray:
        """The tip's own deflection (µm, :meth:`tip_deflection_um`) of rollout state rows (..., nstate):
        the sum of the lever's joints, which the optical reading is not with ``lever.second_mode``.

        Parameters
        ----------
        states : ndarray
            Rows in this stage's state layout (:attr:`state_spec`).
        """
        return np.asarray(states)[..., self.lever_state_q].sum(axis=-1)

    def check_state(self) -> None:
        """Raise :class:`SimulationError` on a MuJoCo warning, a non-finite state or a diverged scanner
        (beyond :attr:`divergence_limit_um`), naming the time."""
        d = self.data
        for w in range(len(d.warning)):
            if d.warning[w].number > 0:
                name = mujoco.mjtWarning(w).name
                raise SimulationError(
                    f"MuJoCo warning {name} at t = {self.t_s:.6f} s (count {d.warning[w].number})", self.t_s
                )
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise SimulationError(f"non-finite state at t = {self.t_s:.6f} s", self.t_s)
        lim = self.divergence_limit_um
        if np.any(np.abs(self.true_position_um()) > lim):
            raise SimulationError(
                f"scanner diverged at t = {self.t_s:.6f} s: |position| > {lim:g} µm (10x the range)", self.t_s
            )

    # -- stepping ---------------------------------------------------------------------------
    def tick(self, u_x_v: float, u_y_v: float, check: bool = True) -> np.ndarray:
        """Hold the voltages over one controller period; return the next sensor reading (µm).

        Parameters
        ----------
        u_x_v, u_y_v : float
            Drive voltages of the x and y axes (V), held until the next tick; they pass the
            drive chain (:attr:`drive`), and :attr:`u_hold` holds what the actuator got.
        check : bool
            After the tick, raise :class:`SimulationError` on a MuJoCo warning, a non-finite
            state or a diverged scanner (beyond :attr:`divergence_limit_um`).
        """
        if self.drive_stepper is not None:
            u_x_v, u_y_v = self.drive_stepper.step(u_x_v, u_y_v)
        d = self.data
        remaining = self.substeps
        acq = self.acq_steps
        first = self.blend_first_substep
        v_z = None  # the z drive the actuator gets (the z loop's voltage after the z hysteresis)
        if self.z_loop is not None:  # the z loop reads the deflection signal now, its voltage holds over the tick
            reading = self.deflection_nm()
            if self.z_noise_nm is not None:
                reading += self.z_noise_nm[self.tick_index]
            elif self.config.sensor.deflection_noise_nm_rms > 0:
                reading += self._z_noise.normal(0.0, self.config.sensor.deflection_noise_nm_rms)
            u_z = float(self.z_loop.step(reading - self.z_setpoint_nm))
            if self.z_drive is None:
                v_z_prev, v_z = self.u_z_hold, u_z
            else:
                v_z_prev = self.z_drive.v
                v_z = self.z_drive.step(u_z)
            self.u_z_hold = u_z
        if first:  # the first substep holds the ZOH blend (as held_voltages), scalars: this is the tick loop
            d.ctrl[self.act[0]] = zoh_blend(self.u_hold[0], u_x_v)
            d.ctrl[self.act[1]] = zoh_blend(self.u_hold[1], u_y_v)
            if v_z is not None:
                d.ctrl[self.z_act] = zoh_blend(v_z_prev, v_z)
        else:
            d.ctrl[self.act[0]] = u_x_v
            d.ctrl[self.act[1]] = u_y_v
            if v_z is not None:
                d.ctrl[self.z_act] = v_z
        while remaining:
            n = min(remaining, acq - self._steps_done % acq, 1 if first else remaining)
            mujoco.mj_step(self.model, d, nstep=n)
            if first:
                first = False
                d.ctrl[self.act[0]] = u_x_v
                d.ctrl[self.act[1]] = u_y_v
                if v_z is not None:
                    d.ctrl[self.z_act] = v_z
            self._steps_done += n
            remaining -= n
            if self._steps_done % acq == 0:
                self._acq.add(
                    self._steps_done * self.model.opt.timestep * 1e-3,
                    self.true_position_um(),
                    self.deflection_nm(),
                    self.z_nm(),
                )
        self.u_hold[0], self.u_hold[1] = u_x_v, u_y_v
        self.tick_index += 1
        self.t_s = self.tick_index / self.fs_hz
        if check:
            self.check_state()
        self.last_reading = self.sensors.update(self.true_position_um())
        return self.last_reading

    def simulate_open_loop(
        self, u_v: np.ndarray, start_xy_um=None, block_ticks: int = 4000, progress=None
    ) -> OpenLoopResult:
        """Apply a voltage sequence (n, 2), one row per controller tick, from rest.

        Runs in C through ``mujoco.rollout`` in blocks (bit-identical to a Python loop).
        The scanner starts at rest at ``start_xy_um`` (default: where ``u_v[0]`` holds it). The
        voltages go through the drive chain first (:attr:`drive`: hysteresis, creep, the tube's
        drift, from that rest state), as in a closed-loop run.
        A MuJoCo warning or divergence stops the run and returns the part simulated so far
        with ``complete=False`` (and raises :class:`SimulationError` carrying it).

        Parameters
        ----------
        u_v : array_like, shape (n, 2)
            Voltage of each tick (V), held from that tick to the next.
        start_xy_um : array_like, shape (2,), optional
            Rest position of the scanner at the start (µm); default the static position of ``u_v[0]``.
        block_ticks : int
            Ticks per ``mujoco.rollout`` call (a speed and memory setting; the result does not depend on it).
        progress : tqdm-like, optional
            Progress bar with ``update(n_ticks)``, advanced after each block; None for none.

        Raises
        ------
        ConfigError
            ``u_v`` has a bad shape or non-finite values.
        SimulationError
            The run stopped early; its ``partial`` is the :class:`OpenLoopResult` so far.
        """
        from mujoco import rollout

        u = np.asarray(u_v, dtype=float)
        require(
            u.ndim == 2 and u.shape[1] == 2 and len(u) >= 1, f"u_v must have shape (n, 2) with n >= 1, got {u.shape}"
        )
        require(bool(np.all(np.isfinite(u))), "u_v contains non-finite voltages")
        n = len(u)
        if start_xy_um is None:
            start_xy_um = self._static_position(u[0])
        self.reset(start_xy_um)
        act = self.drive.apply(u, self.u_hold)  # the drive chain (u itself when it is linear)
        m, d = self.model, self.data
        ns = self.substeps
        true = np.empty((n, 2))
        defl = np.full(n, np.nan)
        true[0] = self.true_position_um()
        if self.has_lever:
            defl[0] = self.deflection_nm()
        state = self.layout.empty()
        mujoco.mj_getState(m, d, state, self.state_spec)
        qx, qy = self.state_q["x"], self.state_q["y"]
        done = 1
        message = ""
        complete = True
        k = 0
        while k < n - 1:
            kb = min(block_ticks, n - 1 - k)
            ctrl = np.zeros((1, kb * ns, m.nu))
            prev = act[k - 1] if k > 0 else self.u_hold
            ctrl[0, :, self.act] = self.substep_controls(act[k : k + kb], prev).T
            st, _ = rollout.rollout(m, d, state[None, :], ctrl, control_spec=mujoco.mjtState.mjSTATE_CTRL.value)
            st = st[0]
            at_ticks = st[ns - 1 :: ns]
            true[k + 1 : k + 1 + kb, 0] = at_ticks[:, qx]
            true[k + 1 : k + 1 + kb, 1] = at_ticks[:, qy]
            if self.has_lever:
                defl[k + 1 : k + 1 + kb] = self.deflection_from_states_nm(at_ticks)
            state = st[-1].copy()
            bad = ~np.all(np.isfinite(at_ticks), axis=1) | np.any(
                np.abs(at_ticks[:, [qx, qy]]) > self.divergence_limit_um, axis=1
            )
            if np.any(bad):
                first = int(np.argmax(bad))
                done = k + 1 + first
                complete = False
                message = f"scanner diverged or became non-finite at t = {done / self.fs_hz:.6f} s"
                break
            k += kb
            done = k + 1
            if progress is not None:
                progress.update(kb)
        mujoco.mj_setState(m, d, state, self.state_spec)
        mujoco.mj_forward(m, d)
        self.tick_index = done - 1
        self.t_s = self.tick_index / self.fs_hz
        if complete:
            self.check_state()
        true = true[:done]
        sensor = self.sensors.block(true, initial_um=true[0])
        res = OpenLoopResult(
            t_s=np.arange(done) / self.fs_hz,
            u_v=u[:done],
            sensor_um=sensor,
            true_um=true,
            deflection_nm=defl[:done],
            complete=complete,
            message=message,
        )
        if not complete:
            raise SimulationError(message, done / self.fs_hz, partial=res)
        return res

    def substep_controls(self, u_ticks: np.ndarray, u_before) -> np.ndarray:
        """Per-physics-step voltages (kb * substeps, 2) for ticks ``u_ticks`` (kb, 2).

        Each tick's voltage is repeated over its substeps; with :attr:`blend_first_substep`
        the first substep holds the mean of the previous and the new voltage.

        Parameters
        ----------
        u_ticks : array_like, shape (kb, 2)
            Voltage of each tick (V).
        u_before : array_like, shape (2,)
            Voltage held before the first of ``u_ticks`` (V).
        """
        ns = self.substeps
        u_ticks = np.asarray(u_ticks, dtype=float)
        prev = np.vstack([np.asarray(u_before, dtype=float).reshape(1, 2), u_ticks[:-1]])
        steps = np.arange(len(u_ticks) * ns)
        return held_voltages(u_ticks, prev, steps // ns, steps % ns == 0 if self.blend_first_substep else None)

    def _static_position(self, u0_v) -> np.ndarray:
        """Where constant voltages ``u0_v`` hold the scanner (µm)."""
        K, B = self._static_map()
        return np.linalg.solve(K, B @ np.asarray(u0_v, dtype=float))


_DAMPRATIO_CACHE: dict = {}
#: peak-to-peak rest deflection (nm) above which an underdamped contact is warned about
CHATTER_WARN_NM = 0.01


def restitution_dampratio(config: StageConfig) -> float:
    """The contact damping ratio for ``contact.restitution`` (1 for 0): calibrated once per lever,
    contact law and physics step on a TGQ1 probe stage (:func:`twin.model.contact.calibrate_dampratio`;
    the law does not depend on the sample), then cached.

    Parameters
    ----------
    config : StageConfig
        The stage configuration.
    """
    from dataclasses import replace

    from twin.core.parameters import TGQ1Config
    from twin.model.contact import calibrate_dampratio, rest_chatter_nm

    e = config.contact.restitution
    if e <= 0:
        return 1.0
    key = repr((config.contact, config.lever, config.physics.contact_dt_us, config.physics.contact_timeconst_us))
    if key not in _DAMPRATIO_CACHE:
        probe = Stage(
            replace(config, sample=TGQ1Config(), contact=replace(config.contact, restitution=0.0)), scene="lever"
        )
        zeta = calibrate_dampratio(probe, e)
        _DAMPRATIO_CACHE[key] = zeta
        checked = Stage(replace(config, sample=TGQ1Config()), scene="lever")  # now cached: no recursion
        chatter = rest_chatter_nm(checked)
        if chatter > CHATTER_WARN_NM:
            import warnings

            warnings.warn(
                f"contact.restitution = {e:g}: the tip dropped onto a face chatters by {chatter:.2g} nm "
                f"peak to peak at {config.physics.contact_dt_us:g} µs steps, for ever (a limit cycle of the "
                f"underdamped soft contact, a numerical ringing in every image; it goes with a finer "
                f"physics.contact_dt_us: 0.25 µs rests at e = 0.95, docs/physics.md#contact-mechanics)",
                RuntimeWarning,
                stacklevel=2,
            )
    return _DAMPRATIO_CACHE[key]
