"""Gains files: one TOML file per scenario, validated before anything runs.

Every section and key is documented in docs/gains.md, generated from this module. Unknown keys, wrong
types, non-finite numbers, vectors of the wrong length and gains out of range are errors that name
the file, the key and the value; nothing falls back to a default silently (the documented defaults
are listed in docs/gains.md).
"""

from __future__ import annotations

import difflib
import math
import sys
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

# the two network designs' constants belong to the method
from ..control.layouts import HIGH_GAIN_NODES, HIGH_GAIN_VARSIGMA, LEARNING_RATE, LEARNING_VARSIGMA
from ..errors import ConfigError, ConfigErrors

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
Neg = Annotated[float, Field(lt=0)]
Vec = list[float]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class RobotSection(_Section):
    urdf: str | None = None
    """Path to the URDF, relative to the gains file."""
    name: str | None = None
    """An example-robot-data robot (ur5, panda, ...), instead of ``urdf``."""
    locked_joints: list[str] = []
    """Joints the controller does not drive, fixed at their neutral position (the Panda's fingers)."""


class InitialSection(_Section):
    q: Vec | None = None
    """x1(0) [rad] or [m]; absent: q_d(0), the run starts on the reference."""
    dq: Vec | None = None
    """x2(0) [rad/s] or [m/s]; absent: q_d'(0) when q is absent too, else zeros."""


class ReferenceSection(_Section):
    kind: Literal["sinusoid", "waypoints", "file", "cartesian"]
    amplitude: Vec | None = None
    """sinusoid: [rad] or [m] per joint"""
    omega: list[Pos] | None = None
    """sinusoid: [rad/s] per joint"""
    phase: Vec | None = None
    """sinusoid: [rad] per joint (default zeros)"""
    offset: Vec | None = None
    """sinusoid: [rad] or [m] per joint (default zeros)"""
    points: list[Vec] | None = None
    """waypoints: joint-space points, one row of n values each [rad] or [m]"""
    times: list[NonNeg] | None = None
    """waypoints, cartesian: the time of each point [s], increasing"""
    durations: list[Pos] | None = None
    """waypoints, cartesian: instead of times, each segment's duration [s] (the first point at 0)"""
    interpolation: Literal["quintic", "spline"] | None = None
    """waypoints, cartesian: quintic segments that rest at each point (default), or a C2 cubic
    spline through the points"""
    dwell: NonNeg | list[NonNeg] | None = None
    """waypoints, cartesian (quintic): the rest at each point [s], one value or one per point"""
    repeat: bool = False
    """waypoints, file, cartesian: the path cycles (its last point must equal its first)"""
    path: str | None = None
    """file: a CSV or NPZ trajectory, relative to the gains file"""
    frame: str | None = None
    """cartesian: the URDF frame that follows the positions (an end effector)"""
    positions: list[Vec] | None = None
    """cartesian: the frame's positions [x, y, z] [m] in the world frame"""
    orientations: list[Vec] | None = None
    """cartesian: the frame's orientation at each position, roll-pitch-yaw [rad]; absent: only
    the position is followed"""
    posture: Vec | None = None
    """cartesian: the joint configuration [rad] or [m] the inverse kinematics pulls the joints the
    poses leave free towards (null space), so that a closed path returns to the configuration it
    starts from; absent: initial.q, or the middle of the joint limits (0 for a continuous joint)"""


#: The keys each reference kind takes (beside ``kind``), and those it needs.
REFERENCE_KEYS = {
    "sinusoid": ({"amplitude", "omega", "phase", "offset"}, {"amplitude", "omega"}),
    "waypoints": ({"points", "times", "durations", "interpolation", "dwell", "repeat"}, {"points"}),
    "file": ({"path", "repeat"}, {"path"}),
    "cartesian": (
        {"frame", "positions", "orientations", "posture", "times", "durations", "interpolation", "dwell", "repeat"},
        {"frame", "positions"},
    ),
}


class ControllerSection(_Section):
    kind: Literal["model_based", "state_feedback", "output_feedback", "computed_torque", "pd_gravity"]
    K: list[Pos] | None = None
    """[1/s]; absent: chosen per joint by the gain rule (armbound.sim.rates), min(50, 3 K1_i / max M_ii)."""
    K1: list[Pos] | None = None
    """[N m] or [N]; absent: chosen per joint by the gain rule (armbound.sim.rates) from the URDF's
    inertia, gravity and effort along the reference, the control rate and the observer."""
    K0: list[Pos] | None = None
    """[N m] or [N] the coefficient of tanh(z1 / z1_scale) (the paper's 1); absent: 1, or in
    sampled mode with K1 also absent, chosen with K1 by the rate rule. The bounds are
    +-(K0 + K1 + |mu|)."""
    z1_scale: list[Pos] | None = None
    """[rad] or [m] the scale of that term, tanh(z1 / z1_scale) (the paper's 1): below 1 it holds
    gravity with a small error where the rate keeps K1 small. Absent: 1, or chosen with K0."""
    mu_plus: list[Pos] | None = None
    """Budget of the psi term; absent: effort - K0 - K1 from the URDF effort limits."""
    mu_minus: list[Neg] | None = None
    """Budget of the psi term; absent: -(effort - K0 - K1)."""
    Kp: list[NonNeg] | None = None
    """computed_torque [1/s^2], pd_gravity [N m/rad] or [N/m]: the baselines' position gain;
    absent: the bandwidth of the bounded controllers of K and K1 (armbound.control.baselines)."""
    Kd: list[NonNeg] | None = None
    """computed_torque [1/s], pd_gravity [N m s/rad] or [N s/m]: the baselines' velocity gain;
    absent: as Kp."""


InputName = Literal["q", "dq", "z1", "z2", "qd", "dqd"]


class NetworkSection(_Section):
    design: Literal["learning", "high_gain", "tracking"] = "tracking"
    """tracking (the default): the learning design with a proportional feedback on z2 inside the
    network's bounded term (feedback_gain from its rule), so that it holds a path it has not
    learned yet. learning: gamma from learning_rate, no leak, centres over one period of a
    periodic reference: the weights converge to psi along the path and keep it. high_gain: the
    first default (gamma = 1e4, varsigma = 1e-2, 600 centres over the run), a bounded
    high-gain feedback whose one-node twin tracks as well; it learns nothing that it keeps."""
    layout: Literal["grid", "halton", "reference"] = "reference"
    """grid: tensor grid of ``levels``; halton: quasi-random centres in [-1, 1]^d; reference
    (the default): centres laid along the reference trajectory. Centres live in the scaled
    inputs."""
    inputs: list[InputName] | None = Field(default=None, min_length=1, max_length=6)
    """Which parts of Z = [q, q', z1, z2, q_d, q_d'] the network reads; default the paper's
    [q, dq, z1, z2] for grid, the reference [qd, dqd] otherwise."""
    scaling: Literal["none", "reference"] | None = None
    """none: the raw inputs (the paper; the default for grid); reference (the default
    otherwise): q and q' shifted and scaled by the reference's centre and amplitude, z1 by
    0.1 rad, z2 by 1 rad/s."""
    levels: list[float] | None = Field(default=None, min_length=1, max_length=16)
    """grid: the levels of each input (the paper: [-1, 1])."""
    nodes: Annotated[int, Field(gt=0, le=1 << 16)] | None = None
    """halton and reference: the number of centres l (reference: 150 per period of the slowest
    joint over the span of the centres, high_gain: 600; halton: 600)."""
    eta2: Pos | None = None
    """Squared width eta^2 in scaled units; grid: required; else default (width x spacing)^2."""
    width: Pos = 4.0
    """halton and reference without eta2: eta = width x the centres' spacing."""
    normalize: bool = False
    """Divide phi by its sum (normalised RBF); the paper does not."""
    seed: Annotated[int, Field(ge=0)] = 0
    """halton: the scrambling seed."""
    gamma: list[NonNeg] | None = None
    """Gamma_i = gamma_i I; default learning_rate * K1_i / mean ||phi||^2 along the reference
    (high_gain: 1e4)."""
    learning_rate: Annotated[float, Field(gt=0, le=1e4)] | None = None
    """[1/s] the rate gamma_i mean||phi||^2 / K1_i that sets gamma when gamma is absent
    (default 1.25)."""
    varsigma: NonNeg | None = None
    """The sigma-modification; default 0 (high_gain: 1e-2)."""
    feedback_gain: list[NonNeg] | None = None
    """[N m s/rad] or [N s/m] per joint: k_f of the feedback inside the network's bounded term,
    B tanh((theta^T phi - k_f z2) / B), which is not stored. Default 0; tracking: the rule
    k_f,i = max(0, 4000 /s x m_i - K1_i), m_i the lightest M_ii along the reference (output
    feedback: 1 / (M^-1)_ii), in continuous time, and 0 in sampled mode, whose rate rule sizes
    K1 alone. The default gamma then follows K1 + k_f, the z2 loop's gain."""
    signal: Literal["z2", "tanh"] | None = None
    """What the law integrates: z2 (the paper's (32); the high_gain default) or tanh z2 (the
    learning default: identical for small z2, but a pass with a large error, an arm sagging
    under gravity, writes a bounded amount into the weights)."""
    theta0: float = 0.0
    load: str | None = None
    """A network.npz (relative to the gains file) written by an earlier run: its centres, widths,
    inputs and scaling, and its weights as theta_hat(0). gamma and varsigma still come from this
    section (gamma = 0 keeps the weights frozen)."""
    max_nodes: Annotated[int, Field(gt=0, le=1 << 16)] = 1 << 16
    """Refuse layouts with more nodes than this (memory: n * l weights)."""

    def resolved(self) -> NetworkSection:
        """The section with the layout-dependent defaults filled in."""
        grid = self.layout == "grid"
        upd: dict[str, object] = {}
        if self.inputs is None:
            upd["inputs"] = ["q", "dq", "z1", "z2"] if grid else ["qd", "dqd"]
        high = self.design == "high_gain"
        if self.varsigma is None:
            upd["varsigma"] = HIGH_GAIN_VARSIGMA if high else LEARNING_VARSIGMA
        if self.signal is None:
            upd["signal"] = "z2" if high else "tanh"
        if self.scaling is None:
            upd["scaling"] = "none" if grid else "reference"
        if high and not grid and self.nodes is None:
            upd["nodes"] = HIGH_GAIN_NODES
        if not high and self.gamma is None and self.learning_rate is None:
            upd["learning_rate"] = LEARNING_RATE
        return self.model_copy(update=upd)


class ObserverSection(_Section):
    lambda1: Pos
    rho: Pos | list[Pos] | None = None
    """[s], one value or one per joint; default per joint lambda1 M_eff / (4 K1_i) with M_eff the
    lightest 1 / (M^-1)_ii along the reference (half the rate rule's limit), within
    [1e-5, 1e-2] s and, in sampled mode, at least the control period."""
    pi1: Vec | None = None
    """pi1(0) [rad] or [m]; default the measured q(0), so the estimate starts at rest."""
    pi2: Vec | None = None


#: [rad] The accuracy a run keeps when its file gives neither accuracy nor rtol and atol.
DEFAULT_ACCURACY = 1e-5
#: [1/rad] rtol per radian of accuracy, per engine (a sampled run's plant integration and the
#: scipy engine take the explicit engine's): measured by benchmarks/accuracy_map.py so that every
#: scenario it runs stays within its accuracy with margin (docs/method.md, "Integration engines").
RTOL_PER_ACCURACY = {"implicit": 3.0, "fast": 0.1, "scipy": 0.1}
#: atol / rtol.
ATOL_PER_RTOL = 1e-2
#: [rad] The loosest accuracy: beyond it the rule's rtol leaves the range it was measured in.
MAX_ACCURACY = 1e-3


def tolerances(accuracy: float, engine: str = "implicit", mode: str = "continuous") -> tuple[float, float]:
    """The engine's (rtol, atol) for an accuracy [rad] or [m]: the measured rule."""
    rtol = accuracy * RTOL_PER_ACCURACY["fast" if mode == "sampled" else engine]
    return rtol, rtol * ATOL_PER_RTOL


class SimulationSection(_Section):
    duration: Annotated[float, Field(gt=0, le=1e5)]
    """[s]"""
    engine: Literal["implicit", "fast", "scipy"] = "implicit"
    """implicit: armbound's RODAS4 (L-stable Rosenbrock, order 4, one Jacobian per step: the
    default); fast: armbound's compiled Dormand-Prince 5(4), step for step scipy's RK45; scipy:
    scipy's solver classes (method). Continuous mode only: a sampled run integrates the plant
    between samples with Dormand-Prince."""
    method: Literal["RK45", "DOP853", "RK23"] = "RK45"
    """scipy's method (engine = "scipy"); the fast engine is RK45."""
    accuracy: Annotated[float, Field(gt=0, le=MAX_ACCURACY)] | None = None
    """[rad] or [m]: the largest |q - q_exact| the run should stay within, q_exact the exact
    solution of the same loop. The engine's tolerances follow from it by a measured rule
    (docs/method.md, "Integration engines"): rtol = 3 x accuracy / (1 rad) for the implicit
    engine, 0.1 x accuracy / (1 rad) for RK45 (fast, scipy and a sampled run's plant), and
    atol = rtol / 100. Absent: 1e-5, unless rtol and atol are given (the validated section then
    holds None: the tolerances are the file's own)."""
    rtol: Annotated[float, Field(gt=0, lt=1)] = tolerances(DEFAULT_ACCURACY)[0]
    """The engine's relative tolerance, given together with atol instead of accuracy; absent:
    from accuracy."""
    atol: Annotated[float, Field(gt=0, lt=1)] = tolerances(DEFAULT_ACCURACY)[1]
    """The engine's absolute tolerance, given together with rtol instead of accuracy; absent:
    from accuracy."""
    output_dt: Annotated[float, Field(gt=0)] = 1e-3
    """Sampling period of the saved time series [s]; default 1 ms, and in sampled mode the whole
    number of control periods nearest to 1 ms (at least one)."""
    max_step: Pos = math.inf
    """[s]"""
    mode: Literal["continuous", "sampled"] = "continuous"
    """continuous: controller states integrated with the plant; sampled: the controller runs at
    control_rate with zero-order hold and the plant is integrated between samples."""
    control_rate: Annotated[float, Field(gt=0, le=1e5)] = 1000.0
    """[Hz], sampled mode only (at most 100 kHz)"""
    velocity: Literal["measured", "difference", "observer"] | None = None
    """sampled mode only: the velocity the controller gets. measured: the true q' (the default
    for state_feedback and model_based); difference: q_d' plus the backward difference of the
    measured tracking error q - q_d, low-pass filtered (velocity_filter); observer: the
    high-gain observer's estimate (what output_feedback uses, and its only choice)."""
    velocity_filter: Pos | None = None
    """[s] sampled mode, velocity = "difference": the time constant of the first-order filter
    on the differences (default 2 control periods)."""
    quantization_q: NonNeg = 0.0
    """[rad] or [m] sampled mode: the encoder resolution; the measured q is rounded to it before
    the noise is added (0: none)."""
    delay_samples: Annotated[int, Field(ge=0, le=1000)] = 0
    """sampled mode: the measurement reaches the controller this many control periods late."""
    delay_compensation: bool = True
    """sampled mode: the controller knows delay_samples and evaluates its reference (errors and
    network inputs) at the time the measurement was taken, t - delay_samples / control_rate, as
    a loop with time-stamped measurements does; false compares the late measurement with the
    present reference (a lag error of about q_d' times the delay)."""
    noise_q: NonNeg = 0.0
    """standard deviation of the noise added to measured q [rad] or [m], sampled mode only"""
    seed: Annotated[int, Field(ge=0)] = 0
    """seed of the measurement noise"""

    @model_validator(mode="before")
    @classmethod
    def _tolerances_follow_the_accuracy(cls, data: Any) -> Any:
        """Without rtol and atol, the tolerances follow from accuracy (default 1e-5) by the
        engine's rule; with rtol or atol beside accuracy, validate_scenario reports the conflict
        first. A bad accuracy, engine or mode is left to the field's own check."""
        if isinstance(data, dict) and "rtol" not in data and "atol" not in data:
            acc = data.get("accuracy", DEFAULT_ACCURACY)
            engine, mode = data.get("engine", "implicit"), data.get("mode", "continuous")
            if (
                isinstance(acc, (int, float))
                and not isinstance(acc, bool)
                and 0 < acc <= MAX_ACCURACY
                and engine in RTOL_PER_ACCURACY
                and mode in ("continuous", "sampled")
            ):
                rtol, atol = tolerances(float(acc), engine, mode)
                data = {**data, "accuracy": acc, "rtol": rtol, "atol": atol}
        return data

    @model_validator(mode="before")
    @classmethod
    def _output_dt_follows_the_control_rate(cls, data: Any) -> Any:
        """Without output_dt, a sampled run records whole control periods (nearest 1 ms)."""
        if isinstance(data, dict) and data.get("mode") == "sampled" and "output_dt" not in data:
            rate = data.get("control_rate", 1000.0)
            if isinstance(rate, (int, float)) and not isinstance(rate, bool) and math.isfinite(rate) and rate > 0:
                data = {**data, "output_dt": max(1, round(1e-3 * rate)) / rate}
        return data

    limit_margin: Annotated[float, Field(ge=0, le=1e3)] = 0.5
    """[rad] or [m]: the run stops when a joint goes this far beyond its URDF position limits"""
    velocity_cap: Annotated[float, Field(gt=0, le=1e6)] | None = None
    """[rad/s] or [m/s]: the run stops when a joint moves faster; default 100 x each joint's URDF
    velocity limit (none where the URDF gives none)"""


PerJoint = NonNeg | list[NonNeg]


class PayloadSection(_Section):
    mass: NonNeg
    """[kg]"""
    frame: str | None = None
    """The URDF frame (a link or a joint) the payload is fixed to; absent: the last frame of the
    chain (the end effector or the flange)."""
    offset: Annotated[Vec, Field(min_length=3, max_length=3)] = [0.0, 0.0, 0.0]
    """[m] its centre of mass [x, y, z] in the frame."""
    inertia: Annotated[Vec, Field(min_length=6, max_length=6)] | None = None
    """[kg m^2] its rotational inertia about its centre of mass in the frame's axes, [ixx, ixy,
    ixz, iyy, iyz, izz] (the URDF's order); absent: a point mass."""


class FrictionSection(_Section):
    viscous: PerJoint | None = None
    """b [N m s/rad] or [N s/m], one value for every joint or one per joint: the joint feels
    -b q'."""
    coulomb: PerJoint | None = None
    """c [N m] or [N], one value or one per joint: the joint feels -c tanh(q' / smoothing), a
    smoothed -c sign(q')."""
    smoothing: Pos = 0.05
    """v_s [rad/s] or [m/s]: the velocity over which the Coulomb term turns (76 % of c at
    q' = v_s, 96 % at 2 v_s)."""


class PlantSection(_Section):
    payload: PayloadSection | None = None
    """A rigid body fixed to a frame of the robot."""
    mass_scale: Pos | dict[str, Pos] = 1.0
    """Factor on the links' masses and inertias: one number for every link, or a table of link
    names (the links left out keep 1)."""
    inertia_scale: Pos | dict[str, Pos] = 1.0
    """Further factor on the links' rotational inertias about their centres of mass (the masses
    stay): one number, or per link by name."""
    friction: FrictionSection | None = None
    """Joint friction, viscous and Coulomb."""
    damping: PerJoint | None = None
    """[N m s/rad] or [N s/m], one value or one per joint: more viscous damping, added to
    friction.viscous (the URDF's <dynamics damping>, which Pinocchio's model leaves out)."""
    armature: PerJoint | None = None
    """[kg m^2] or [kg], one value or one per joint: rotor inertia reflected through the gear,
    added to M's diagonal."""
    torque_scale: Annotated[float, Field(gt=0, le=10)] | list[Annotated[float, Field(gt=0, le=10)]] | None = None
    """One value or one per joint: the actuator's gain error; the joint receives torque_scale x
    the commanded torque."""


class Scenario(_Section):
    """A validated gains file."""

    name: str | None = None
    description: str = ""
    robot: RobotSection
    initial: InitialSection = InitialSection()
    reference: ReferenceSection
    controller: ControllerSection
    network: NetworkSection | None = None
    observer: ObserverSection | None = None
    simulation: SimulationSection
    plant: PlantSection | None = None
    """The simulated robot's differences from its URDF, which no controller sees."""


def _key(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def load_scenario(path: str | Path) -> tuple[Scenario, Path]:
    """Read and validate a gains file. Returns the scenario and the resolved file path.

    Raises:
        ConfigError: unreadable file, TOML syntax error, unknown key, wrong type or range.
    """
    path = Path(path)
    return validate_scenario(read_toml(path, "a TOML gains file"), path), path


def read_toml(path: str | Path, what: str = "a TOML file") -> dict:
    """The TOML table of a file; errors name the file (no such file, a directory, syntax)."""
    return read_toml_bytes(path, what)[0]


def read_toml_bytes(path: str | Path, what: str = "a TOML file", role: str = "gains") -> tuple[dict, bytes]:
    """The TOML table of a file and the bytes it was read from (read once: a regular file within
    :data:`armbound.io.inputs.CAPS`; a UTF-8 byte order mark is skipped)."""
    from .inputs import InputFileError, read_input

    path = Path(path)
    if not path.exists():
        raise ConfigError(path, None, "no such file")
    if path.is_dir():
        raise ConfigError(path, None, f"is a directory, expected {what}")
    try:
        data = read_input(path, role)
        return tomllib.loads(data.decode("utf-8-sig")), data
    except InputFileError as exc:
        raise ConfigError(path, None, f"{exc}, expected {what}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(path, None, f"cannot read: {exc.__class__.__name__}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, None, f"TOML syntax error: {exc}") from None


def _check_tolerance_keys(raw: dict, path: Path) -> None:
    """simulation.accuracy sets rtol and atol: it stands alone, and rtol and atol go together."""
    sim = raw.get("simulation") if isinstance(raw, dict) else None
    if not isinstance(sim, dict):
        return
    given = [k for k in ("rtol", "atol") if k in sim]
    if "accuracy" in sim and given:
        raise ConfigError(
            path,
            "simulation.accuracy",
            f"sets rtol and atol; give simulation.accuracy or simulation.rtol and simulation.atol, not both "
            f"(simulation.{given[0]} = {sim[given[0]]!r} is given too)",
            sim["accuracy"],
        )
    if len(given) == 1:
        other = "atol" if given[0] == "rtol" else "rtol"
        raise ConfigError(
            path,
            f"simulation.{given[0]}",
            f"needs simulation.{other} beside it (or give simulation.accuracy [rad] instead of both)",
            sim[given[0]],
        )


def validate_scenario(raw: dict, path: Path) -> Scenario:
    """Validate a gains-file table read from ``path`` (errors name it, the key and the value)."""
    _check_tolerance_keys(raw, path)
    try:
        scenario = Scenario.model_validate(raw)
    except ValidationError as exc:
        # Every error at once, one per line; an unknown key explains a "missing" one (a misspelled
        # section), so unknown keys come first.
        order = {"extra_forbidden": 0, "missing": 2}
        errs = sorted(exc.errors(), key=lambda e: order.get(e["type"], 1))
        unknown = [e for e in errs if e["type"] == "extra_forbidden"]
        meant: dict[int, str] = {}  # an unknown key that is a misspelling of a missing one
        for m in [e for e in errs if e["type"] == "missing"]:
            for u in unknown:
                if (
                    u["loc"][:-1] == m["loc"][:-1]
                    and isinstance(u["loc"][-1], str)
                    and isinstance(m["loc"][-1], str)
                    and difflib.SequenceMatcher(None, u["loc"][-1], m["loc"][-1]).ratio() >= 0.6
                ):
                    meant[id(u)] = m["loc"][-1]
                    m["type"] = "explained"
        found = []
        for err in errs:
            key = _key(err["loc"])
            if err["type"] == "explained":
                continue
            if err["type"] == "missing":
                found.append(ConfigError(path, key, "is required"))
            elif err["type"] == "extra_forbidden":
                hint = f" (did you mean {meant[id(err)]!r}?)" if id(err) in meant else ""
                found.append(ConfigError(path, key, "unknown key" + hint, err.get("input")))
            else:
                found.append(ConfigError(path, key, err["msg"], err.get("input")))
        unique = list({e.key: e for e in reversed(found)}.values())[::-1]  # one per key (union branches)
        raise (unique[0] if len(unique) == 1 else ConfigErrors(unique)) from None
    _check_sections(scenario, path)
    return scenario


def _check_reference(r: ReferenceSection, path: Path) -> None:
    allowed, needed = REFERENCE_KEYS[r.kind]
    given = set(r.model_fields_set) - {"kind"}
    for key in sorted(given - allowed):
        raise ConfigError(
            path,
            f"reference.{key}",
            f"is not a key of reference.kind = {r.kind!r} (its keys: {', '.join(sorted(allowed))})",
            getattr(r, key),
        )
    for key in sorted(needed - given):
        raise ConfigError(path, f"reference.{key}", f"is required for reference.kind = {r.kind!r}")
    if r.kind in ("waypoints", "cartesian"):
        if (r.times is None) == (r.durations is None):
            raise ConfigError(path, "reference.times", "give exactly one of reference.times and reference.durations")
        pts = r.points if r.kind == "waypoints" else r.positions
        key = "reference.points" if r.kind == "waypoints" else "reference.positions"
        assert pts is not None  # a needed key of both kinds, checked above (TOML has no null)
        if len(pts) < 2:
            raise ConfigError(path, key, f"needs at least two points, got {len(pts)}", pts)
        widths = {len(p) for p in pts}
        if r.kind == "cartesian" and widths != {3}:
            bad = next(i for i, p in enumerate(pts) if len(p) != 3)
            raise ConfigError(path, f"{key}[{bad}]", "must be [x, y, z] in m", pts[bad])
        if len(widths) > 1:
            bad = next(i for i, p in enumerate(pts) if len(p) != len(pts[0]))
            raise ConfigError(
                path, f"{key}[{bad}]", f"has {len(pts[bad])} entries, the first point {len(pts[0])}", pts[bad]
            )
        if r.times is not None:
            if len(r.times) != len(pts):
                raise ConfigError(path, "reference.times", f"has {len(r.times)} entries for {len(pts)} points", r.times)
            for i in range(1, len(r.times)):
                if not r.times[i] > r.times[i - 1]:
                    raise ConfigError(
                        path,
                        f"reference.times[{i}]",
                        f"must be above the time before it, {r.times[i - 1]:g} s",
                        r.times[i],
                    )
        elif r.durations is not None and len(r.durations) != len(pts) - 1:  # not None: exactly one is given
            raise ConfigError(
                path, "reference.durations", f"has {len(r.durations)} entries for {len(pts) - 1} segments", r.durations
            )
        if isinstance(r.dwell, list) and len(r.dwell) != len(pts):
            raise ConfigError(path, "reference.dwell", f"has {len(r.dwell)} entries for {len(pts)} points", r.dwell)
        if r.dwell is not None and r.interpolation == "spline":
            raise ConfigError(
                path,
                "reference.dwell",
                "needs interpolation = 'quintic' (a spline does not rest at its points)",
                r.dwell,
            )
        if r.orientations is not None and len(r.orientations) != len(pts):
            raise ConfigError(
                path,
                "reference.orientations",
                f"has {len(r.orientations)} entries for {len(pts)} positions",
                r.orientations,
            )
        if r.orientations is not None:
            for i, o in enumerate(r.orientations):
                if len(o) != 3:
                    raise ConfigError(path, f"reference.orientations[{i}]", "must be roll-pitch-yaw [rad], 3 values", o)
        if r.repeat:
            last = pts[-1] if r.kind == "waypoints" else pts[-1]
            if any(abs(a - b) > 1e-9 for a, b in zip(pts[0], last)) or (
                r.orientations is not None
                and any(abs(a - b) > 1e-9 for a, b in zip(r.orientations[0], r.orientations[-1]))
            ):
                raise ConfigError(
                    path,
                    f"{key}[{len(pts) - 1}]",
                    "with repeat = true the path must close: its last point must equal its first",
                    pts[-1],
                )


#: The controller kinds that use the (nominal) model and no network.
MODEL_KINDS = ("model_based", "computed_torque", "pd_gravity")

#: The smallest rtol a double-precision step can honour: 10 machine epsilons.
MIN_RTOL = 10 * float(np.finfo(float).eps)


def _check_sections(s: Scenario, path: Path) -> None:
    if s.simulation.rtol < MIN_RTOL and s.simulation.accuracy is not None:
        raise ConfigError(
            path,
            "simulation.accuracy",
            f"gives rtol = {s.simulation.rtol:.2g}, below what double precision resolves; at least "
            f"{s.simulation.accuracy * MIN_RTOL / s.simulation.rtol:.2g}",
            s.simulation.accuracy,
        )
    if s.simulation.rtol < MIN_RTOL:
        raise ConfigError(
            path,
            "simulation.rtol",
            f"is below what double precision resolves; at least {MIN_RTOL:.2g} (10 machine epsilons)",
            s.simulation.rtol,
        )
    if s.name is not None:
        from .outdir import check_name

        why = check_name(s.name)
        if why is not None:
            raise ConfigError(path, "name", f"{why} (it names the run folder)", s.name)
    _check_reference(s.reference, path)
    locked = s.robot.locked_joints
    if len(set(locked)) != len(locked):
        twice = next(j for j in locked if locked.count(j) > 1)
        raise ConfigError(path, "robot.locked_joints", f"names {twice!r} twice", locked)
    if (s.robot.urdf is None) == (s.robot.name is None):
        raise ConfigError(
            path,
            "robot",
            "give exactly one of robot.urdf (a file) and robot.name (an example-robot-data robot)",
            {k: v for k, v in (("urdf", s.robot.urdf), ("name", s.robot.name)) if v},
        )
    kind = s.controller.kind
    modelled = kind in MODEL_KINDS
    if modelled and s.network is not None:
        raise ConfigError(path, "network", f"is not used by controller.kind = {kind!r}; remove it")
    for key in ("Kp", "Kd"):
        if getattr(s.controller, key) is not None and kind not in ("computed_torque", "pd_gravity"):
            raise ConfigError(
                path,
                f"controller.{key}",
                f"is a gain of controller.kind = 'computed_torque' and 'pd_gravity', not {kind!r}",
                getattr(s.controller, key),
            )
    if not modelled and s.network is None:
        raise ConfigError(path, "network", f"is required for controller.kind = {kind!r}")
    if kind != "output_feedback" and s.observer is not None:
        raise ConfigError(path, "observer", f"is not used by controller.kind = {kind!r}; remove it")
    if kind == "output_feedback" and s.observer is None:
        raise ConfigError(path, "observer", "is required for controller.kind = 'output_feedback'")
    net = s.network
    if net is not None:
        if net.inputs is not None and len(set(net.inputs)) != len(net.inputs):
            raise ConfigError(path, "network.inputs", "names an input twice", net.inputs)
        needed, unused = (("levels", "eta2"), ("nodes", "width", "seed")) if net.layout == "grid" else ((), ("levels",))
        if net.gamma is not None and net.learning_rate is not None:
            raise ConfigError(
                path,
                "network.learning_rate",
                "sets gamma when gamma is absent; give one of network.gamma and network.learning_rate",
                net.learning_rate,
            )
        if net.design == "high_gain" and net.learning_rate is not None:
            raise ConfigError(
                path, "network.learning_rate", "is not used by network.design = 'high_gain'", net.learning_rate
            )
        for key in needed:
            if getattr(net, key) is None:
                raise ConfigError(path, f"network.{key}", f"is required for network.layout = {net.layout!r}")
        for key in unused:
            if key in net.model_fields_set:
                raise ConfigError(
                    path, f"network.{key}", f"is not used by network.layout = {net.layout!r}", getattr(net, key)
                )
        if net.load is not None:
            for key in sorted(
                net.model_fields_set
                - {"load", "gamma", "varsigma", "max_nodes", "design", "learning_rate", "signal", "feedback_gain"}
            ):
                raise ConfigError(
                    path,
                    f"network.{key}",
                    "is not used with network.load (the file defines the network and its weights)",
                    getattr(net, key),
                )
        if net.layout != "halton" and "seed" in net.model_fields_set:
            raise ConfigError(path, "network.seed", f"is not used by network.layout = {net.layout!r}", net.seed)
    if s.simulation.engine == "fast" and s.simulation.method != "RK45":
        raise ConfigError(
            path,
            "simulation.method",
            "the fast engine implements RK45 (Dormand-Prince 5(4)) only; set simulation.engine = 'scipy'",
            s.simulation.method,
        )
    if s.simulation.engine == "implicit" and "method" in s.simulation.model_fields_set:
        raise ConfigError(
            path,
            "simulation.method",
            "applies to simulation.engine = 'scipy' (and 'fast', which is RK45); the implicit engine is RODAS4",
            s.simulation.method,
        )
    sim = s.simulation
    if sim.mode == "continuous":
        for key in (
            "control_rate",
            "noise_q",
            "seed",
            "velocity",
            "velocity_filter",
            "quantization_q",
            "delay_samples",
            "delay_compensation",
        ):
            if key in sim.model_fields_set:
                raise ConfigError(
                    path, f"simulation.{key}", "applies to simulation.mode = 'sampled' only", getattr(sim, key)
                )
    else:
        of = s.controller.kind == "output_feedback"
        if of and sim.velocity not in (None, "observer"):
            raise ConfigError(
                path,
                "simulation.velocity",
                "output_feedback estimates the velocity with its observer; use 'observer' or leave it out",
                sim.velocity,
            )
        if not of and sim.velocity == "observer":
            raise ConfigError(
                path,
                "simulation.velocity",
                "needs the observer of controller.kind = 'output_feedback'; use 'measured' or 'difference'",
                sim.velocity,
            )
        if sim.velocity_filter is not None and sim.velocity != "difference":
            raise ConfigError(
                path,
                "simulation.velocity_filter",
                "applies to simulation.velocity = 'difference' only",
                sim.velocity_filter,
            )
        ratio = sim.output_dt * sim.control_rate
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                path,
                "simulation.output_dt",
                f"must be a whole number of control periods (1 / {sim.control_rate:g} s)",
                sim.output_dt,
            )
    if s.simulation.output_dt > s.simulation.duration:
        raise ConfigError(
            path,
            "simulation.output_dt",
            f"exceeds simulation.duration = {s.simulation.duration}",
            s.simulation.output_dt,
        )


def check_lengths(s: Scenario, n: int, path: Path) -> None:
    """Every per-joint vector must have ``n`` entries (``n`` from the robot)."""
    vectors = {
        "initial.q": s.initial.q,
        "initial.dq": s.initial.dq,
        "reference.amplitude": s.reference.amplitude,
        "reference.omega": s.reference.omega,
        "reference.phase": s.reference.phase,
        "reference.offset": s.reference.offset,
        "reference.posture": s.reference.posture,
        "controller.K": s.controller.K,
        "controller.K1": s.controller.K1,
        "controller.K0": s.controller.K0,
        "controller.z1_scale": s.controller.z1_scale,
        "controller.mu_plus": s.controller.mu_plus,
        "controller.mu_minus": s.controller.mu_minus,
        "controller.Kp": s.controller.Kp,
        "controller.Kd": s.controller.Kd,
    }
    if s.network is not None:
        vectors["network.gamma"] = s.network.gamma
        vectors["network.feedback_gain"] = s.network.feedback_gain
    if s.observer is not None:
        if isinstance(s.observer.rho, list):
            vectors["observer.rho"] = s.observer.rho
        vectors["observer.pi1"] = s.observer.pi1
        vectors["observer.pi2"] = s.observer.pi2
    p = s.plant
    if p is not None:
        fr = p.friction
        for key, v in (
            ("plant.damping", p.damping),
            ("plant.armature", p.armature),
            ("plant.torque_scale", p.torque_scale),
            ("plant.friction.viscous", None if fr is None else fr.viscous),
            ("plant.friction.coulomb", None if fr is None else fr.coulomb),
        ):
            vectors[key] = v if isinstance(v, list) else None
    wrong = [
        ConfigError(path, key, f"has {len(v)} entries, the robot has {n} joints", v)
        for key, v in vectors.items()
        if v is not None and len(v) != n
    ]
    if wrong:
        raise wrong[0] if len(wrong) == 1 else ConfigErrors(wrong)
    net = s.network.resolved() if s.network is not None else None
    if net is not None and net.load is None:
        assert net.inputs is not None  # resolved() fills it in
        d = n * len(net.inputs)
        if net.layout == "grid":
            assert net.levels is not None  # needed for a grid, checked by _check_sections
            nodes = len(net.levels) ** d
            if nodes > net.max_nodes:
                raise ConfigError(
                    path,
                    "network.levels",
                    f"gives {len(net.levels)}^{d} = {nodes} nodes, above network.max_nodes = "
                    f"{net.max_nodes}; use layout = 'halton' or 'reference', or fewer inputs",
                    net.levels,
                )
        elif net.nodes is not None and net.nodes > net.max_nodes:
            raise ConfigError(path, "network.nodes", f"above network.max_nodes = {net.max_nodes}", net.nodes)
