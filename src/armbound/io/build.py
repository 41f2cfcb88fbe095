"""From a validated gains file to a plant, a controller and an initial state."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..control import (
    BoundedGains,
    Controller,
    ModelBasedController,
    OutputFeedbackNN,
    StateFeedbackNN,
)
from ..control.base import budgets_for
from ..control.layouts import build_network, default_gamma
from ..control.observer import HighGainObserver
from ..control.reference import Sinusoid
from ..errors import Collector, ConfigError
from ..sim.plant import PinocchioPlant
from ..sim.rates import default_rho
from ..sim.robots import robot_urdf
from ..sim.trajectories import check_limits
from .config import Scenario, SimulationSection, check_lengths


@dataclass
class Setup:
    """Everything a run needs.

    Attributes:
        name: scenario name (the gains file's ``name`` or its stem).
        source: the gains file, or ``None`` when built in code.
        plant: the Pinocchio plant.
        controller: the controller.
        q0, dq0: initial plant state [rad] / [m], [rad/s] / [m/s].
        simulation: integration settings.
        layout: the network layout named in the gains file, if any.
    """

    name: str
    source: Path | None
    plant: PinocchioPlant
    controller: Controller
    q0: np.ndarray
    dq0: np.ndarray
    simulation: SimulationSection
    layout: str | None = None
    chosen: list[str] = field(default_factory=list)
    """the values a rule chose because the gains file left them out: ``"K"``, ``"K1"`` (the gain
    rule), ``"mu_plus"``, ``"mu_minus"`` (from the URDF efforts), ``"rho"`` (the observer's rule),
    ``"gamma"`` (from the network's learning rate)."""
    reference_peaks: dict | None = None
    """``peak_velocity`` and ``peak_acceleration`` of the reference per joint, from the
    pre-run limit check."""
    source_bytes: bytes | None = None
    """the gains file as read (what the run folder's gains.toml holds)."""
    inputs: list = field(default_factory=list)
    """every file the run read, as read (:class:`armbound.io.inputs.InputRecord`): the gains
    file, the URDF and its meshes, a trajectory file, a network file."""
    nominal_plant: PinocchioPlant | None = None
    """The URDF's model, when ``plant`` (what the simulation integrates) differs from it (a
    gains file's ``[plant]``): what the controllers and the rules were given."""

    @property
    def nominal(self) -> PinocchioPlant:
        """The model the controllers know: the URDF's (``plant`` itself without a mismatch)."""
        return self.nominal_plant if self.nominal_plant is not None else self.plant


def setup_from_parts(
    plant: PinocchioPlant, controller: Controller, q0, dq0=None, name: str = "custom", **simulation
) -> Setup:
    """A :class:`Setup` built in code; ``simulation`` takes the ``[simulation]`` keys of a gains
    file (``duration`` [s] is required), validated the same way."""
    from pydantic import ValidationError

    try:
        sim = SimulationSection(**simulation)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise ValueError(f"simulation.{'.'.join(map(str, err['loc']))}: {err['msg']}") from None
    q0 = np.asarray(q0, dtype=float)
    dq0 = np.zeros(plant.n) if dq0 is None else np.asarray(dq0, dtype=float)
    if q0.shape != (plant.n,) or dq0.shape != (plant.n,) or controller.n != plant.n:
        raise ValueError(f"q0, dq0 and the controller must have the plant's {plant.n} joints")
    return Setup(name, None, plant, controller, q0, dq0, sim)


def _arr(v, n, default=0.0):
    return np.full(n, default) if v is None else np.asarray(v, dtype=float)


def build(scenario: Scenario, path: Path, meshes_required: bool = True, source_bytes: bytes | None = None) -> Setup:
    """Construct the run described by ``scenario`` (read from ``path``). ``meshes_required=False``:
    the robot will not be drawn, so a missing mesh is a warning. ``source_bytes``: the gains
    file as read, recorded and copied into the run folder."""
    from .inputs import record

    records = [] if source_bytes is None else [record("gains", path, source_bytes)]
    rob = scenario.robot
    if rob.name is not None:
        try:
            urdf, package_dir = robot_urdf(rob.name)
        except ValueError as exc:
            raise ConfigError(path, "robot.name", str(exc), rob.name) from None
        plant = PinocchioPlant.from_urdf(
            urdf,
            origin=path,
            key="robot.name",
            written=rob.name,
            locked_joints=rob.locked_joints,
            package_dirs=[package_dir],
            meshes_required=meshes_required,
        )
    else:
        assert rob.urdf is not None  # exactly one of robot.name and robot.urdf (config._check_sections)
        plant = PinocchioPlant.from_urdf(
            path.parent / rob.urdf,
            origin=path,
            written=rob.urdf,
            locked_joints=rob.locked_joints,
            meshes_required=meshes_required,
        )
    records += plant.inputs
    n = plant.n
    # the checks that need no run, all at once (one line each): lengths first, as the others need them
    check_lengths(scenario, n, path)
    found = Collector()
    reference = None
    with found:
        reference = make_reference(scenario, plant, path, records)
    c = scenario.controller
    sim = scenario.simulation
    o = scenario.observer if c.kind == "output_feedback" else None
    rule = None
    if reference is not None and (c.K is None or c.K1 is None):
        from ..sim.rates import rule_gains, sampled_loop

        sampled = sim.mode == "sampled"
        rule = rule_gains(
            plant,
            reference,
            sim.duration,
            sim.control_rate if sampled else None,
            None if o is None else o.lambda1,
            None if o is None else o.rho,
            sampled_loop(sim, c.kind) if sampled and c.K1 is None and c.K0 is None and c.z1_scale is None else None,
        )
    K = rule.K if c.K is None and rule is not None else (None if c.K is None else np.asarray(c.K, dtype=float))
    K1 = rule.K1 if c.K1 is None and rule is not None else (None if c.K1 is None else np.asarray(c.K1, dtype=float))
    rule_k0 = rule is not None and c.K1 is None and c.K0 is None and c.z1_scale is None and rule.K0 is not None
    K0 = np.ones(n) if c.K0 is None else np.asarray(c.K0, dtype=float)
    S0 = np.ones(n) if c.z1_scale is None else np.asarray(c.z1_scale, dtype=float)
    if rule_k0 and rule is not None and rule.K0 is not None:
        K0 = rule.K0
        S0 = rule.z1_scale if rule.z1_scale is not None else S0
    mu_plus = mu_minus = None
    if K1 is not None:
        with found:
            mu_plus, mu_minus = _budgets(c, plant, path, K1, K0)
    reference_peaks = None
    if reference is not None:
        with found:
            reference_peaks = check_limits(plant, reference, scenario.simulation.duration, path)
    start = reference(0.0) if reference is not None else None
    given_q = scenario.initial.q is not None
    q0 = np.asarray(scenario.initial.q, dtype=float) if given_q else (start.q.copy() if start is not None else None)
    if given_q:  # a start taken from the reference is checked with it
        assert q0 is not None
        with found:
            _check_limits(plant, q0, path)
    with found:
        _check_magnitudes(scenario, {"K": K, "K1": K1, "K0": K0, "mu_plus": mu_plus, "mu_minus": mu_minus}, path)
    simulated = None
    if scenario.plant is not None:
        from ..sim.mismatch import simulated_plant

        with found:
            simulated = simulated_plant(plant, scenario.plant, path)
    found.raise_any()
    # without an error, the reference was made (and q0 with it)
    assert reference is not None and start is not None and q0 is not None
    gains = BoundedGains.make(K, K1, mu_plus, mu_minus, K0, S0)
    if scenario.initial.dq is not None:
        dq0 = np.asarray(scenario.initial.dq, dtype=float)
    else:
        dq0 = start.dq.copy() if not given_q else np.zeros(n)
    q0 = wrap_continuous(plant, q0, start.q)
    if c.kind == "model_based":
        controller: Controller = ModelBasedController(gains, reference, model=plant)
    elif c.kind in ("computed_torque", "pd_gravity"):
        controller = make_baseline(c.kind, gains, reference, plant, scenario.simulation.duration, c.Kp, c.Kd)
    else:
        net = scenario.network
        assert net is not None  # required for a network controller (config._check_sections)
        rho_rule = rule.rho if (rule_k0 and rule is not None and rule.rho is not None) else None
        kf = feedback_gains(net, plant, reference, scenario.simulation.duration, gains, sim, o, rho_rule)
        k_z2 = gains.K1 + kf  # the z2 loop's gain: gamma follows it (docs/learning.md)
        if net.load is not None:
            network, theta0 = _stored_network(net, plant, path, reference, scenario.simulation.duration, k_z2, records)
            network = dataclasses.replace(network, feedback=kf)
        else:
            try:
                network = build_network(net, n, reference, scenario.simulation.duration, k_z2)
                network = dataclasses.replace(network, feedback=kf)
            except (ValueError, OverflowError) as exc:
                if "eta2" in str(exc) or isinstance(exc, OverflowError):  # a square double precision cannot hold
                    key, value = ("network.eta2", net.eta2) if net.eta2 is not None else ("network.width", net.width)
                    raise ConfigError(
                        path, key, f"gives a squared width eta^2 that double precision cannot use ({exc})", value
                    ) from None
                raise ConfigError(path, "network", str(exc)) from None
            _check_widths(network, net, path)
            theta0 = net.theta0
        if c.kind == "state_feedback":
            controller = StateFeedbackNN(gains, reference, network=network, theta0=theta0)
        else:
            assert o is not None  # required for output_feedback (config._check_sections)
            pi0 = (q0.copy() if o.pi1 is None else _arr(o.pi1, n), _arr(o.pi2, n))
            dt = 1.0 / sim.control_rate if sim.mode == "sampled" else 0.0
            rho = (
                default_rho(o.lambda1, plant, reference, sim.duration, k_z2, dt)
                if o.rho is None
                else np.asarray(o.rho, dtype=float)
            )
            if o.rho is None and rule_k0 and rule is not None and rule.rho is not None:
                rho = np.where(np.isfinite(rule.rho), rule.rho, rho)  # the sampled design's
            controller = OutputFeedbackNN(
                gains, reference, network=network, theta0=theta0, observer=HighGainObserver(o.lambda1, rho), pi0=pi0
            )
    layout = scenario.network.layout if scenario.network is not None else None
    chosen = (
        []
        if rule is None
        else (["K"] if c.K is None else []) + (["K1"] if c.K1 is None else []) + (["K0", "z1_scale"] if rule_k0 else [])
    )
    chosen += [k for k in ("mu_plus", "mu_minus") if getattr(c, k) is None]  # from the efforts
    if o is not None and o.rho is None:
        chosen.append("rho")
    if scenario.network is not None and scenario.network.gamma is None and scenario.network.resolved().learning_rate:
        chosen.append("gamma")
    net_s = scenario.network
    if net_s is not None and net_s.feedback_gain is None and net_s.design == "tracking":
        chosen.append("feedback_gain")
    return Setup(
        scenario.name or path.stem,
        path,
        simulated if simulated is not None else plant,
        controller,
        q0,
        dq0,
        scenario.simulation,
        layout,
        chosen,
        reference_peaks,
        source_bytes,
        records,
        plant if simulated is not None else None,
    )


def make_baseline(kind: str, gains: BoundedGains, reference, model: PinocchioPlant, duration: float, Kp=None, Kd=None):
    """The baseline ``kind`` (``"computed_torque"`` or ``"pd_gravity"``) with the model ``model``
    (the nominal one), clamped into the bounds of ``gains``; ``Kp``, ``Kd`` left out: the rule of
    :func:`armbound.control.baselines.baseline_gains`, with the inertia along ``reference``
    over ``duration`` [s]."""
    from ..control.baselines import BASELINES, baseline_gains
    from ..sim.rates import along_reference

    if Kp is None or Kd is None:
        a = along_reference(model, reference, duration)
        kp, kd = baseline_gains(kind, gains.K, gains.K1, np.sqrt(a.m_min * a.m_max))
        Kp = kp if Kp is None else Kp
        Kd = kd if Kd is None else Kd
    return BASELINES[kind](gains, reference, model=model, Kp=np.asarray(Kp, float), Kd=np.asarray(Kd, float))


def make_reference(scenario: Scenario, plant: PinocchioPlant, path: Path, records: list | None = None):
    """The joint reference of ``[reference]``: a sinusoid, or a :class:`Piecewise` from
    waypoints, a trajectory file or a Cartesian path (inverse kinematics on ``plant``)."""
    from ..sim import trajectories as tj

    r, n = scenario.reference, plant.n
    if r.kind == "sinusoid":
        return Sinusoid(np.asarray(r.amplitude, float), np.asarray(r.omega, float), _arr(r.phase, n), _arr(r.offset, n))
    if r.posture is not None:
        _check_limits(plant, np.asarray(r.posture, dtype=float), path, "reference.posture")
    try:
        if r.kind == "waypoints":
            return tj.waypoints(r, n, path)
        if r.kind == "file":
            return tj.file_reference(r, list(plant.joint_names), path, records)
        bounded = np.isfinite(plant.lower) & np.isfinite(plant.upper)  # continuous joints: 0
        mid = np.where(bounded, 0.5 * (np.where(bounded, plant.lower, 0.0) + np.where(bounded, plant.upper, 0.0)), 0.0)
        seed = np.asarray(scenario.initial.q, dtype=float) if scenario.initial.q is not None else mid
        return tj.cartesian_reference(r, plant, seed, path)
    except (ValueError, FloatingPointError, OverflowError, np.linalg.LinAlgError) as exc:
        # what the checks above did not foresee: still one line, naming the section
        raise ConfigError(path, "reference", f"cannot be built: {' '.join(str(exc).split())[:200]}") from None


def feedback_gains(
    net, plant: PinocchioPlant, reference, duration: float, gains: BoundedGains, sim, observer=None, rho_rule=None
) -> np.ndarray:
    """``network.feedback_gain`` k_f [N m s/rad] or [N s/m] per joint: the file's, else 0, and for
    ``design = "tracking"`` the rule (docs/learning.md). In continuous time
    ``k_f,i = max(0, TRACKING_RATE m_i - K1_i)``: the z2 loop, (K1 + k_f) / m_i, at TRACKING_RATE
    [1/s] on the joint's lightest inertia along the reference, m_i = min M_ii (output feedback:
    min 1 / (M^-1)_ii, the inertia the observer's rule reads; where the file gives rho, the rate
    is at most lambda1 / (4 rho), half the observer rule's limit). In sampled mode the same start,
    scaled down until the linearised sampled loop passes the rate rule with K1 + k_f
    (:func:`armbound.sim.rates.sampled_feedback`): 0 where the rate already keeps K1 small.
    ``observer``: the ``[observer]`` section of output feedback; ``rho_rule``: the sampled
    design's rho [s] per joint, where the rule chose it."""
    from ..control.layouts import TRACKING_RATE
    from ..sim.rates import lightest_inertia

    n = plant.n
    K1 = np.asarray(gains.K1, dtype=float)
    if net.feedback_gain is not None:
        return np.asarray(net.feedback_gain, dtype=float)
    if net.design != "tracking":
        return np.zeros(n)
    if sim.mode == "sampled":
        from ..sim.rates import along_reference, sampled_feedback, sampled_loop

        loop = sampled_loop(sim, "output_feedback" if observer is not None else "state_feedback")
        rho = None
        if loop.velocity == "observer":
            assert observer is not None
            if observer.rho is not None:
                rho = np.broadcast_to(np.asarray(observer.rho, dtype=float), (n,))
            elif rho_rule is not None:
                rho = np.where(np.isfinite(rho_rule), rho_rule, loop.dt)
            else:
                rho = default_rho(observer.lambda1, plant, reference, duration, K1, loop.dt)
        along = along_reference(plant, reference, duration)
        half = gains.K0 + K1 + 0.5 * (np.asarray(gains.mu_plus, float) - np.asarray(gains.mu_minus, float))
        lam = None if observer is None else float(observer.lambda1)
        return sampled_feedback(along, loop, gains.K0, gains.z1_scale, K1, gains.K, half, TRACKING_RATE, lam, rho)
    m = lightest_inertia(plant, reference, duration, effective=observer is not None)
    rate = np.full(n, TRACKING_RATE)
    if observer is not None and observer.rho is not None:
        from ..sim.rates import OBSERVER_LIMIT

        rho = np.broadcast_to(np.asarray(observer.rho, dtype=float), (n,))
        rate = np.minimum(rate, 0.5 * OBSERVER_LIMIT * observer.lambda1 / rho)
    return np.maximum(0.0, rate * m - K1)


#: The largest gain or torque budget armbound takes [1/s], [N m] or [N]: a bound mu_c of 1e9 N m
#: is far beyond any actuator, and larger ones overflow the integration (a torque of 1e300 makes
#: q'' infinite within a step).
MAX_GAIN = 1e9
#: The largest initial weight |network.theta0| (the property tests check the bounds for weights
#: up to 1e12).
MAX_THETA0 = 1e12
#: The finest encoder resolution simulation.quantization_q [rad] or [m] (q / quantization_q must
#: stay a finite count), and the largest noise_q [rad] or [m].
MIN_QUANTUM, MAX_NOISE = 1e-12, 1e3
#: The smallest controller.z1_scale [rad] or [m].
MIN_Z1_SCALE = 1e-6


def _check_magnitudes(scenario: Scenario, values: dict, path: Path) -> None:
    """Gains, budgets and the bounds they give (Remark 1) finite and within :data:`MAX_GAIN`;
    theta0, quantization_q and noise_q within theirs (one error per key, naming it)."""
    found = Collector()
    beyond = []  # (key, value, chosen) of each gain beyond the cap: one line for all of them
    for name, v in values.items():
        if v is None:
            continue
        arr = np.asarray(v, dtype=float).reshape(-1)
        with np.errstate(over="ignore", invalid="ignore"):
            bad = np.flatnonzero(~(np.isfinite(arr) & (np.abs(arr) <= MAX_GAIN)))
        if bad.size:
            i = int(bad[0])
            chosen = getattr(scenario.controller, name, None) is None
            beyond.append((f"controller.{name}" if chosen else f"controller.{name}[{i}]", float(arr[i]), chosen))
    if beyond:
        key, value, chosen = beyond[0]
        also = "; ".join(f"{k} = {x:g}" for k, x, _ in beyond[1:])
        found.add(
            ConfigError(
                path,
                key,
                f"is beyond armbound's cap of {MAX_GAIN:g} for gains and torque budgets (the torque "
                "bound K0 + K1 + |mu| must stay a torque double precision can integrate)"
                + (" (chosen by the gain rule or from the effort limits)" if chosen else "")
                + (f"; so is {also}" if also else ""),
                value,
            )
        )
    scales = scenario.controller.z1_scale
    if scales is not None:
        small = [i for i, x in enumerate(scales) if not x >= MIN_Z1_SCALE]
        if small:
            found.add(
                ConfigError(
                    path,
                    f"controller.z1_scale[{small[0]}]",
                    f"must be at least {MIN_Z1_SCALE:g} rad or m (K0 / z1_scale is a stiffness double precision "
                    "must hold)",
                    scales[small[0]],
                )
            )
    net = scenario.network
    if net is not None and scenario.controller.kind != "model_based" and not abs(net.theta0) <= MAX_THETA0:
        found.add(
            ConfigError(path, "network.theta0", f"must be within +-{MAX_THETA0:g} (the initial weight)", net.theta0)
        )
    sim = scenario.simulation
    if 0.0 < sim.quantization_q < MIN_QUANTUM:
        found.add(
            ConfigError(
                path,
                "simulation.quantization_q",
                f"must be 0 (none) or at least {MIN_QUANTUM:g} rad or m: q / quantization_q must stay a finite count",
                sim.quantization_q,
            )
        )
    if not sim.quantization_q <= 1e3:
        found.add(ConfigError(path, "simulation.quantization_q", "must be at most 1000 rad or m", sim.quantization_q))
    if not sim.noise_q <= MAX_NOISE:
        found.add(ConfigError(path, "simulation.noise_q", f"must be at most {MAX_NOISE:g} rad or m", sim.noise_q))
    found.raise_any()


def _check_widths(network, net, path: Path) -> None:
    """The squared widths the layout derived must be finite and > 0 in double precision (a width
    of 1e-200 squares to 0, and 1e200 to inf)."""
    eta2 = np.asarray(network.eta2, dtype=float)
    inv = 1.0 / np.where(eta2 > 0, eta2, np.nan)
    bad = ~(np.isfinite(eta2) & (eta2 > 0) & np.isfinite(inv)) & np.isfinite(network.centres[:, :1]).all(axis=1)
    if network.n_nodes > 1 and bad.any():
        key = "network.eta2" if net.eta2 is not None else "network.width"
        value = net.eta2 if net.eta2 is not None else net.width
        raise ConfigError(
            path,
            key,
            f"gives a squared width eta^2 = {eta2[bad][0]:.3g}, which double precision "
            "cannot use (it must be finite and > 0, and so must 1 / eta^2)",
            value,
        )


def _stored_network(net, plant: PinocchioPlant, path: Path, reference, duration: float, K1, records=None):
    """The network and weights of ``[network] load``, with this file's gamma and varsigma (or
    their defaults, gamma from the rule along this file's reference)."""
    from dataclasses import replace

    from ..control.netfile import NetworkFileError, read_network
    from .inputs import read_input, record, why

    where = path.parent / net.load
    try:
        data = read_input(where, "network") if where.exists() else None
    except OSError as exc:
        raise ConfigError(path, "network.load", f"{where}: {why(exc)}", net.load) from None
    try:
        stored = read_network(where, data)
    except NetworkFileError as exc:
        raise ConfigError(path, "network.load", f"{where}: {exc}", net.load) from None
    assert data is not None  # read_network refuses a missing file
    if records is not None:
        records.append(record("network", where, data))
    if stored.network.n_nodes > net.max_nodes:
        raise ConfigError(
            path,
            "network.load",
            f"{where} has {stored.network.n_nodes} nodes, above network.max_nodes = {net.max_nodes}",
            net.load,
        )
    if stored.joint_names != list(plant.joint_names):
        raise ConfigError(
            path,
            "network.load",
            f"{where} was learned on the joints {stored.joint_names} "
            f"({stored.robot}); this robot has {list(plant.joint_names)}",
            net.load,
        )
    if stored.network.z_dim != 6 * plant.n:
        raise ConfigError(
            path,
            "network.load",
            f"{where} reads a Z of {stored.network.z_dim} entries; this robot's Z has {6 * plant.n}",
            net.load,
        )
    resolved = net.resolved()
    network = replace(stored.network, varsigma=float(resolved.varsigma), signal=resolved.signal)
    gamma = (
        default_gamma(resolved, network, reference, plant.n, duration, K1)
        if net.gamma is None
        else np.asarray(net.gamma, dtype=float)
    )
    return replace(network, gamma=gamma), stored.theta


def _budgets(c, plant: PinocchioPlant, path: Path, k1: np.ndarray, k0: np.ndarray):
    """``mu_plus`` and ``mu_minus`` as given, or from the URDF effort limits so that the
    guaranteed bounds of Remark 1 equal them (:func:`armbound.control.base.budgets_for`)."""
    if c.mu_plus is not None and c.mu_minus is not None:
        return c.mu_plus, c.mu_minus
    effort = np.asarray(plant.effort_limit, dtype=float)
    with np.errstate(invalid="ignore"):  # a joint without an effort limit (inf) is reported below
        derived, derived_minus = budgets_for(k1, -effort, effort, k0)
    found = Collector()
    for i, name in enumerate(plant.joint_names):
        effort = plant.effort_limit[i]
        if not (np.isfinite(effort) and effort > 0):
            found.add(
                ConfigError(
                    path,
                    "controller.mu_plus",
                    f"is needed: joint {name!r} has no effort limit in the URDF ({effort:g})",
                )
            )
        elif derived[i] <= 0:
            if c.K1 is None:
                found.add(
                    ConfigError(
                        path,
                        "controller.K1",
                        f"is left out, and the gain rule's K1[{i}] = {k1[i]:.3g} (at least 1.25 x the "
                        f"gravity along the reference, less 1) leaves no budget within joint {name!r}'s "
                        f"effort limit {effort:g}: give K1, or a reference that needs less torque",
                    )
                )
            else:
                found.add(
                    ConfigError(
                        path,
                        f"controller.K1[{i}]",
                        f"leaves no budget within joint {name!r}'s effort limit {effort:g}: needs K0 + K1 < effort",
                        float(k1[i]),
                    )
                )
    found.raise_any()
    mu_plus = c.mu_plus if c.mu_plus is not None else derived
    mu_minus = c.mu_minus if c.mu_minus is not None else derived_minus
    return mu_plus, mu_minus


def wrap_continuous(plant: PinocchioPlant, q0: np.ndarray, qd0: np.ndarray) -> np.ndarray:
    """``q0`` with each continuous joint moved by whole turns to within pi of the reference's start
    ``qd0`` [rad]: the tracking error starts as the shortest angle, and stays that angle while
    |z1| < pi, because the angle counts turns."""
    cont = np.asarray(getattr(plant, "continuous", np.zeros(len(q0), bool)), dtype=bool)
    if not cont.any():
        return q0
    out = np.array(q0, dtype=float)
    e = out[cont] - qd0[cont]
    out[cont] = qd0[cont] + (e - 2.0 * np.pi * np.round(e / (2.0 * np.pi)))
    return out


def _check_limits(plant: PinocchioPlant, q: np.ndarray, path: Path, key: str = "initial.q") -> None:
    """Every joint of ``q`` within its limits, else one error per joint naming ``key[i]``."""
    found = Collector()
    for i, name in enumerate(plant.joint_names):
        if not plant.lower[i] <= q[i] <= plant.upper[i]:
            found.add(
                ConfigError(
                    path,
                    f"{key}[{i}]",
                    f"outside joint {name!r} limits [{plant.lower[i]:g}, {plant.upper[i]:g}]",
                    float(q[i]),
                )
            )
    found.raise_any()


def load(path: str | Path, meshes_required: bool = True, data: bytes | None = None) -> Setup:
    """Read, validate and build a gains file (``meshes_required``: see :func:`build`);
    ``data``: the file's bytes as read before (a worker process builds the run from what its
    parent read, not from the file as it is now)."""
    import tomllib

    from ..sim.simulation import compile_notice  # the build may compile kernels (the reference's)
    from .config import read_toml_bytes, validate_scenario

    path = Path(path)
    if data is None:
        raw, data = read_toml_bytes(path, "a TOML gains file")
    else:
        raw = tomllib.loads(data.decode("utf-8-sig"))
    with compile_notice():
        return build(validate_scenario(raw, path), path, meshes_required, data)
