"""From a validated gains file to a plant, a controller and an initial state."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import Scenario, SimulationSection, check_lengths, load_scenario
from .controllers import (
    BoundedGains,
    Controller,
    ModelBasedController,
    OutputFeedbackNN,
    StateFeedbackNN,
)
from .errors import ConfigError
from .observer import HighGainObserver
from .plant import PinocchioPlant
from .layouts import build_network, default_gamma
from .robots import robot_urdf
from .reference import Sinusoid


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


def setup_from_parts(plant: PinocchioPlant, controller: Controller, q0, dq0=None, name: str = "custom",
                     **simulation) -> Setup:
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


def build(scenario: Scenario, path: Path) -> Setup:
    """Construct the run described by ``scenario`` (read from ``path``)."""
    rob = scenario.robot
    if rob.name is not None:
        try:
            urdf, package_dir = robot_urdf(rob.name)
        except ValueError as exc:
            raise ConfigError(path, "robot.name", str(exc), rob.name) from None
        plant = PinocchioPlant.from_urdf(urdf, origin=path, key="robot.name", written=rob.name,
                                         locked_joints=rob.locked_joints, package_dirs=[package_dir])
    else:
        plant = PinocchioPlant.from_urdf(path.parent / rob.urdf, origin=path, written=rob.urdf,
                                         locked_joints=rob.locked_joints)
    n = plant.n
    check_lengths(scenario, n, path)
    r = scenario.reference
    reference = Sinusoid(np.asarray(r.amplitude, float), np.asarray(r.omega, float),
                         _arr(r.phase, n), _arr(r.offset, n))
    c = scenario.controller
    mu_plus, mu_minus = _budgets(c, plant, path)
    gains = BoundedGains.make(c.K, c.K1, mu_plus, mu_minus)
    q0 = np.asarray(scenario.initial.q, dtype=float)
    dq0 = _arr(scenario.initial.dq, n)
    _check_limits(plant, q0, path)
    if c.kind == "model_based":
        controller: Controller = ModelBasedController(gains, reference, model=plant)
    else:
        net = scenario.network
        if net.load is not None:
            network, theta0 = _stored_network(net, plant, path, reference, scenario.simulation.duration,
                                              gains.K1)
        else:
            try:
                network = build_network(net, n, reference, scenario.simulation.duration, gains.K1)
            except ValueError as exc:
                raise ConfigError(path, "network", str(exc)) from None
            theta0 = net.theta0
        if c.kind == "state_feedback":
            controller = StateFeedbackNN(gains, reference, network=network, theta0=theta0)
        else:
            o = scenario.observer
            pi0 = (q0.copy() if o.pi1 is None else _arr(o.pi1, n), _arr(o.pi2, n))
            rho = (default_rho(o.lambda1, plant, reference, scenario.simulation.duration, gains.K1)
                   if o.rho is None else np.asarray(o.rho, dtype=float))
            controller = OutputFeedbackNN(gains, reference, network=network, theta0=theta0,
                                          observer=HighGainObserver(o.lambda1, rho), pi0=pi0)
    layout = scenario.network.layout if scenario.network is not None else None
    return Setup(scenario.name or path.stem, path, plant, controller, q0, dq0, scenario.simulation, layout)


def default_rho(lambda1: float, plant: PinocchioPlant, reference, duration: float, K1) -> np.ndarray:
    """The observer's rho per joint [s] when the gains file gives none: lambda1 M_ii / (4 K1_i),
    half the rate rule's limit (:mod:`armbound.rates`), with M_ii the lightest along the
    reference, kept within [1e-5, 1e-2] s."""
    from .rates import OBSERVER_LIMIT, lightest_inertia

    m = lightest_inertia(plant, reference, duration)
    return np.clip(0.5 * OBSERVER_LIMIT * lambda1 * m / np.asarray(K1, dtype=float), 1e-5, 1e-2)


def _stored_network(net, plant: PinocchioPlant, path: Path, reference, duration: float, K1):
    """The network and weights of ``[network] load``, with this file's gamma and varsigma (or
    their defaults, gamma from the rule along this file's reference)."""
    from dataclasses import replace

    from .netfile import NetworkFileError, read_network

    where = path.parent / net.load
    try:
        stored = read_network(where)
    except NetworkFileError as exc:
        raise ConfigError(path, "network.load", f"{where}: {exc}", net.load) from None
    if stored.joint_names != list(plant.joint_names):
        raise ConfigError(path, "network.load", f"{where} was learned on the joints {stored.joint_names} "
                          f"({stored.robot}); this robot has {list(plant.joint_names)}", net.load)
    if stored.network.z_dim != 6 * plant.n:
        raise ConfigError(path, "network.load", f"{where} reads a Z of {stored.network.z_dim} entries; "
                          f"this robot's Z has {6 * plant.n}", net.load)
    resolved = net.resolved()
    network = replace(stored.network, varsigma=float(resolved.varsigma), signal=resolved.signal)
    gamma = (default_gamma(resolved, network, reference, plant.n, duration, K1) if net.gamma is None
             else np.asarray(net.gamma, dtype=float))
    return replace(network, gamma=gamma), stored.theta


def _budgets(c, plant: PinocchioPlant, path: Path):
    """``mu_plus`` and ``mu_minus`` as given, or from the URDF effort limits so that the
    guaranteed bounds 1 + k1 + |mu| equal them: mu^+ = effort - 1 - k1, mu^- = -(effort - 1 - k1)."""
    if c.mu_plus is not None and c.mu_minus is not None:
        return c.mu_plus, c.mu_minus
    k1 = np.asarray(c.K1, dtype=float)
    derived = plant.effort_limit - 1.0 - k1
    for i, name in enumerate(plant.joint_names):
        effort = plant.effort_limit[i]
        if not (np.isfinite(effort) and effort > 0):
            raise ConfigError(path, "controller.mu_plus",
                              f"is needed: joint {name!r} has no effort limit in the URDF ({effort:g})")
        if derived[i] <= 0:
            raise ConfigError(path, f"controller.K1[{i}]",
                              f"leaves no budget within joint {name!r}'s effort limit {effort:g}: "
                              f"needs 1 + K1 < effort", float(k1[i]))
    mu_plus = c.mu_plus if c.mu_plus is not None else derived
    mu_minus = c.mu_minus if c.mu_minus is not None else -derived
    return mu_plus, mu_minus


def _check_limits(plant: PinocchioPlant, q0: np.ndarray, path: Path) -> None:
    for i, name in enumerate(plant.joint_names):
        if not plant.lower[i] <= q0[i] <= plant.upper[i]:
            raise ConfigError(
                path, f"initial.q[{i}]",
                f"outside joint {name!r} limits [{plant.lower[i]:g}, {plant.upper[i]:g}]", float(q0[i]),
            )


def load(path: str | Path) -> Setup:
    """Read, validate and build a gains file."""
    scenario, resolved = load_scenario(path)
    return build(scenario, resolved)
