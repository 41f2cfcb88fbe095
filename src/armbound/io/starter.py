"""Starting on a robot: ``armbound robots``, ``armbound inspect`` and ``armbound init``.

:func:`gains_file` writes a gains file that runs as is on a fixed-base arm, by these rules:

- **Locked joints**: the end effector's and the accessories' (see :mod:`armbound.sim.robots`), so
  that one serial chain is left.
- **The reference**: a sinusoid per joint, omega = 1 rad/s, about the pose where gravity loads
  the joints least for their efforts (the minimum of sum_i (G_i(q) / effort_i)^2 within the
  limits), with an amplitude of 0.3 rad (0.03 m for a prismatic joint), or a fifth of the joint's
  range when that is smaller, kept 0.05 rad (or m) inside the limits. The run starts 0.05 rad
  (or m) off it, at rest.
- **Budgets from the efforts**: mu^+ and mu^- are left out, so that the guaranteed bounds
  mu_c^+- = +-(1 + K1 + mu^+-) equal the URDF's effort limits. A joint without an effort limit
  gets mu^+ = -mu^- = 1 + K1, written out, with a comment.
- **K and K1** from the gain rule of :mod:`armbound.sim.rates`, computed on the robot's inertia and
  gravity along that reference and its efforts, and written out with what limits each.
- The network's default design (state and output feedback), and the observer's lambda1 = 2 with
  rho from the rule (output feedback).
- With ``cartesian``: instead of the sinusoid, a closed four-sided path of the end effector
  (:func:`end_effector`) from its position at the sinusoid's offset, its corners where the frame
  is when the two joints that move it most turn by about :data:`SIDE` m of its motion each
  (:func:`_square`; halved until the inverse kinematics follows the straight sides, up to three
  times), 2 s per side, position only, repeated; ``reference.posture`` is that offset, so that
  the cycle closes.

The file is validated as ``armbound run`` would, before it is written.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple, ParamSpec

import numpy as np
import tomllib

from ..errors import ArmboundError, StarterError
from .config import DEFAULT_ACCURACY

if TYPE_CHECKING:
    from .build import Setup

P = ParamSpec("P")

#: The reference's angular rate [rad/s], amplitude [rad] / [m] and margin to the limits [rad] / [m].
OMEGA = 1.0
AMPLITUDE = {"rad": 0.3, "m": 0.03}
MARGIN = {"rad": 0.05, "m": 0.005}
START_OFFSET = {"rad": 0.05, "m": 0.005}
DURATION = 20.0  # [s]
#: The Cartesian path init writes: about its side [m], each side's duration [s], and how often the
#: side is halved when the inverse kinematics cannot reach it.
SIDE, SIDE_DURATION, SIDE_HALVINGS = 0.05, 2.0, 3
#: Names a tool frame goes by, preferred among frames equally far from the last joint.
TOOL_NAMES = ("tcp", "tool", "ee", "end", "grasp", "tip")
CONTROLLERS = ("state_feedback", "output_feedback", "model_based", "computed_torque", "pd_gravity")


@dataclass
class Target:
    """The robot a command names: an example-robot-data name or a URDF path."""

    label: str
    urdf: Path
    package_dir: Path | None
    robot_name: str | None  # the example-robot-data name, when given by name
    lock: list[str]
    note: str = ""


def resolve_target(target: str) -> Target:
    """A robot name of example-robot-data, or the path of a URDF file."""
    from ..sim.robots import describe, joints_to_lock, suggest, urdf_joints

    path = Path(target)
    if path.suffix.lower() == ".urdf" or path.exists():
        if not path.is_file():
            raise StarterError(f"{target}: no such URDF file")
        try:
            _, joints = urdf_joints(path)
        except Exception as exc:  # noqa: BLE001 - XML errors of any kind
            raise StarterError(f"{target}: cannot read it as a URDF ({' '.join(str(exc).split())[:200]})") from None
        _, lock = joints_to_lock(joints)
        return Target(path.stem, path.resolve(), None, None, lock)
    try:
        info = describe(target)
    except ValueError:
        raise StarterError(
            f"{target}: neither a URDF file nor a robot of example-robot-data; {suggest(target)}"
        ) from None
    if info.problem is not None:
        raise StarterError(f"{target}: {info.problem}")
    assert info.urdf is not None  # describe() sets it when there is no problem
    return Target(target, info.urdf, info.package_dir, target, info.lock, info.note)


def load_plant(t: Target):
    """The Pinocchio plant of ``t`` (meshes not required: init and inspect draw nothing)."""
    from ..sim.plant import PinocchioPlant

    return PinocchioPlant.from_urdf(
        t.urdf, locked_joints=t.lock, package_dirs=[t.package_dir] if t.package_dir else [], meshes_required=False
    )


def _pose(plant, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The pose in [lo, hi] where gravity loads the joints least for their efforts."""
    from scipy.optimize import minimize

    effort = np.where(np.isfinite(plant.effort_limit) & (plant.effort_limit > 0), plant.effort_limit, 1.0)

    def cost(q):
        # a small pull towards zero picks, among poses gravity loads equally, the plainest
        return float(np.sum((plant.gravity(q) / effort) ** 2) + 1e-4 * np.sum((q / np.pi) ** 2))

    rng = np.random.default_rng(0)
    starts = [np.clip(np.zeros(plant.n), lo, hi), 0.5 * (lo + hi)]
    starts += [lo + (hi - lo) * rng.random(plant.n) for _ in range(4)]
    best = min((minimize(cost, s, bounds=list(zip(lo, hi)), method="L-BFGS-B") for s in starts), key=lambda r: r.fun)
    return np.clip(best.x, lo, hi)


def _reference(plant) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(offset, amplitude, q0)`` of the sinusoid init writes (module docstring)."""
    units = plant.joint_units
    amp = np.array([AMPLITUDE[u] for u in units])
    margin = np.array([MARGIN[u] for u in units])
    # revolute joints within one turn of zero, whatever their limits allow
    rad = np.array([u == "rad" for u in units])
    lower = np.where(np.isfinite(plant.lower) & ~plant.continuous, plant.lower, -np.pi)
    upper = np.where(np.isfinite(plant.upper) & ~plant.continuous, plant.upper, np.pi)
    lower = np.where(rad, np.maximum(lower, -np.pi), lower)
    upper = np.where(rad, np.minimum(upper, np.pi), upper)
    span = upper - lower
    amp = np.minimum(amp, 0.2 * span)
    lo, hi = lower + margin + amp, upper - margin - amp
    bad = lo > hi
    lo[bad] = hi[bad] = 0.5 * (lower[bad] + upper[bad])
    offset = _pose(plant, lo, hi)
    start = np.array([START_OFFSET[u] for u in units])
    q0 = np.where(offset + start <= upper - margin / 2, offset + start, offset - start)
    return offset, amp, q0


def _num(v: float, digits: int = 4) -> str:
    v = float(v)
    text = f"{0.0 if abs(v) < 1e-6 else v:.{digits}g}"
    return text if any(c in text for c in ".e") else text + ".0"


def _vec(values, digits: int = 4) -> str:
    return "[" + ", ".join(_num(v, digits) for v in values) + "]"


def end_effector(plant) -> str:
    """The frame init takes as the end effector: of the frames carried by the chain's last joint,
    the one farthest from that joint (the tool's tip: locked grippers and fixed links are carried
    with it); among frames equally far (to 1 um), the last whose name holds one of
    :data:`TOOL_NAMES`, else the last."""
    model = plant.model
    last = model.njoints - 1
    carried = [f for f in model.frames if f.parentJoint == last]
    far = max(round(float(np.linalg.norm(f.placement.translation)), 6) for f in carried)
    best = [f.name for f in carried if round(float(np.linalg.norm(f.placement.translation)), 6) == far]
    named = [b for b in best if any(k in b.lower() for k in TOOL_NAMES)]
    return (named or best)[-1]


def _square(plant, frame: str, q: np.ndarray, amp: np.ndarray, side: float) -> np.ndarray:
    """The corners of the closed path init writes (module docstring), ``(5, 3)`` [m]: the frame's
    positions at ``q``, with joint i turned, with joints i and j turned, with joint j turned,
    and at ``q`` again, where i and j are the two joints that move the frame most at ``q`` and
    each turns by the angle that moves the frame about ``side`` [m] (at most ``amp``, and
    towards the middle of its range): reachable corners whatever the arm, even at a singular
    pose (an arm hanging straight)."""
    import pinocchio as pin

    model, data = plant.model, plant.data
    fid = model.getFrameId(frame)
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacement(model, data, fid)
    J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
    reach = np.linalg.norm(J, axis=0)  # [m/rad] or [m/m]
    if plant.n < 2 or np.sort(reach)[-2] <= 1e-6 * max(float(reach.max()), 1e-9):
        moving = ", ".join(plant.joint_names[k] for k in range(plant.n) if reach[k] > 1e-6 * reach.max()) or "none"
        raise StarterError(
            f"init --cartesian: only {moving} moves frame {frame!r} at the reference's pose (the frame sits on "
            "the last joint's axis: the URDF has no frame beyond it), so no closed path of it has two sides; "
            "give the URDF a frame beyond the last joint (a tool tip), or write the path by hand"
        )
    i, j = sorted(np.argsort(-reach, kind="stable")[:2])
    bounded = np.isfinite(plant.lower) & np.isfinite(plant.upper)
    mid = np.where(bounded, 0.5 * (np.where(bounded, plant.lower, 0.0) + np.where(bounded, plant.upper, 0.0)), 0.0)
    step = np.zeros(plant.n)
    for k in (i, j):
        step[k] = min(float(amp[k]), side / max(float(reach[k]), 1e-9)) * (1.0 if q[k] <= mid[k] else -1.0)

    def at(dq: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(model, data, q + dq)
        pin.updateFramePlacement(model, data, fid)
        return data.oMf[fid].translation.copy()

    di, dj = np.where(np.arange(plant.n) == i, step, 0.0), np.where(np.arange(plant.n) == j, step, 0.0)
    p0 = at(np.zeros(plant.n))
    return np.array([p0, at(di), at(di + dj), at(dj), p0])


#: What ``init --mode sampled`` writes for the measurements: noise [rad] and a 2^17-count
#: encoder's resolution [rad] (2 pi / 2^17), to be set to the robot's own.
SAMPLED_NOISE_Q, SAMPLED_QUANTUM = 1e-4, 4.79e-5


#: init looks for the lowest rate at which the coupled loop holds every joint among the control
#: rate times COUPLED_RATE_STEP^j, j = 1 ... COUPLED_RATE_STEPS (by bisection).
COUPLED_RATE_STEP, COUPLED_RATE_STEPS = 1.25, 10


def _coupled_rate(setup, run_s: float, rate: float, lam, loop) -> float:
    """The lowest rate [Hz] of ``rate`` times COUPLED_RATE_STEP^j at which the sampled rule's
    gains hold every joint (:func:`armbound.sim.rates.rule_gains` names no joint too light),
    inf if none up to COUPLED_RATE_STEPS steps; the gains' design is assumed to get no worse as
    the rate rises (a bisection)."""
    from ..sim.rates import rule_gains

    def holds(j: int) -> bool:
        r = rate * COUPLED_RATE_STEP**j
        return not rule_gains(setup.plant, setup.controller.reference, run_s, r, lam, None, loop.at_rate(r)).too_light

    lo, hi = 0, COUPLED_RATE_STEPS  # lo fails (the rate asked), hi is tried first
    if not holds(hi):
        return float("inf")
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if holds(mid) else (mid, hi)
    return rate * COUPLED_RATE_STEP**hi


def _check_options(
    controller: str, mode: str, control_rate: float, velocity: str | None, delay: int
) -> tuple[str, str | None]:
    """init's options checked (a :class:`StarterError` naming the flag), and ``(controller,
    velocity)`` as the sampled mode completes them: the velocity's default, and output feedback
    for ``--velocity observer``."""
    if controller not in CONTROLLERS:
        raise StarterError(f"--controller {controller}: must be one of {', '.join(CONTROLLERS)}")
    sampled = mode == "sampled"
    if mode not in ("continuous", "sampled"):
        raise StarterError(f"--mode {mode}: must be continuous or sampled")
    if not sampled and (velocity is not None or delay):
        raise StarterError("--velocity and --delay need --mode sampled")
    if sampled:
        if not (np.isfinite(control_rate) and 0 < control_rate <= 1e5):
            raise StarterError(f"--control-rate {control_rate:g}: must be in (0, 1e5] Hz")
        if not (0 <= delay <= 1000):
            raise StarterError(f"--delay {delay}: must be 0 to 1000 samples")
        if velocity is None:
            velocity = "observer" if controller == "output_feedback" else "difference"
        if velocity == "observer" and controller == "state_feedback":
            controller = "output_feedback"  # the observer is output feedback's
        if velocity not in ("difference", "observer"):
            raise StarterError(f"--velocity {velocity}: must be difference or observer")
        if velocity == "observer" and controller != "output_feedback":
            raise StarterError(f"--velocity observer: needs --controller output_feedback, not {controller}")
        if velocity == "difference" and controller == "output_feedback":
            raise StarterError("--velocity difference: output_feedback estimates the velocity with its observer")
    return controller, velocity


def _bounds_text(names: list[str], no_effort: list[int]) -> str:
    """The description's words on the torque bounds, given the joints without an effort limit."""
    if not no_effort:
        return "bounds from the URDF efforts"
    if len(no_effort) == len(names):
        return "no effort in the URDF: bounds +-2 (1 + K1), to be set"
    return f"bounds from the URDF efforts ({', '.join(names[i] for i in no_effort)}: none in the URDF, +-2 (1 + K1))"


class StarterFile(NamedTuple):
    """A gains file ``armbound init`` writes: its ``text``, and the run it builds (``setup``,
    checked as ``armbound run`` would check it)."""

    text: str
    setup: Setup


def starter_file(
    target: str,
    controller: str = "state_feedback",
    out: Path | None = None,
    cartesian: bool = False,
    mode: str = "continuous",
    control_rate: float = 1000.0,
    velocity: str | None = None,
    delay: int = 0,
    duration: float | None = None,
) -> StarterFile:
    """A gains file for ``target`` that runs as is (module docstring). ``out``: where
    it will be written (a URDF path is written relative to it); ``cartesian``: a closed Cartesian
    path of the end effector instead of the sinusoid. ``mode = "sampled"``: a loop at
    ``control_rate`` [Hz] with the velocity from ``velocity`` (``"difference"``, or
    ``"observer"`` for output feedback) and ``delay`` samples of delay, with gains that satisfy
    the rate rule; refused, naming the joint and the lowest rate that would work, where no gain
    can. Returns the text and the run it builds."""
    from .. import __version__
    from .build import build
    from .config import validate_scenario

    controller, velocity = _check_options(controller, mode, control_rate, velocity, delay)
    sampled = mode == "sampled"
    run_s = DURATION if duration is None else float(duration)
    t = resolve_target(target)
    plant = load_plant(t)
    offset, amp, q0 = _reference(plant)
    n = plant.n
    names = plant.joint_names
    no_effort = [i for i in range(n) if not (np.isfinite(plant.effort_limit[i]) and plant.effort_limit[i] > 0)]
    bounds_text = _bounds_text(names, no_effort)
    out = Path(out) if out is not None else Path(f"{t.label}.toml")
    if t.robot_name is not None:
        robot = f'name = "{t.robot_name}"'
    else:
        import os

        rel = os.path.relpath(t.urdf, out.resolve().parent)
        robot = f'urdf = "{rel}"'
    locked = "[" + ", ".join(f'"{j}"' for j in t.lock) + "]"
    sections = {"robot": robot, "locked": locked}
    sinusoid_lines = [
        "# A sinusoid about the pose where gravity loads the joints least for their efforts,",
        "# inside the joint limits (continuous joints: within one turn).",
        'kind = "sinusoid"',
        f"amplitude = {_vec(amp)}   # [rad] or [m]",
        f"omega = {_vec(np.full(n, OMEGA))}   # [rad/s]",
        f"phase = {_vec(np.zeros(n))}   # [rad]",
        f"offset = {_vec(offset)}   # [rad] or [m]",
    ]
    reference_lines: list[str] = []
    frame = end_effector(plant) if cartesian else ""

    def cartesian_lines(side: float) -> list[str]:
        corners = _square(plant, frame, offset, amp, side)
        return [
            f"# A closed path of the end effector, about {side:g} m a side, from its position at the pose where",
            "# gravity loads the joints least; `armbound inspect "
            + target
            + " --frames` lists the frames and their poses.",
            'kind = "cartesian"',
            f'frame = "{frame}"',
            "positions = [   # [m], world frame",
            *(f"  {_vec(c, 6)}," for c in corners),
            "]",
            f"durations = {_vec(np.full(4, SIDE_DURATION))}   # [s] per side, resting at each corner",
            "repeat = true",
            f"posture = {_vec(offset)}   # [rad] or [m]: the joints the path leaves free are pulled here",
        ]

    def text(K=None, K1=None, mu=None, limited=None, K0=None, rho=None, S0=None) -> str:
        lines = [
            f"# Gains file for {t.label}, written by `armbound init {target}{' --cartesian' if cartesian else ''}` "
            f"(armbound {__version__}).",
            "# It runs as is: `armbound run " + out.name + "`. The rules behind each value: docs/cli.md",
            '# ("armbound init"); `armbound inspect ' + target + "` shows the robot's joints and limits.",
            f'name = "{t.label}"',
            f'description = "{t.label}, {controller.replace("_", "-")} control, {bounds_text}"',
            "",
            "[robot]",
            sections["robot"],
            f"locked_joints = {sections['locked']}   # end effector and accessories, fixed at their neutral position",
            "",
            "# Joints, in order: " + ", ".join(names),
            "[initial]",
            f"q = {_vec(q0)}   # [rad] or [m]: 0.05 rad (0.005 m) off the reference, at rest",
            f"dq = {_vec(np.zeros(n))}",
            "",
            "[reference]",
            *(reference_lines if cartesian else sinusoid_lines),
            "",
            "[controller]",
            f'kind = "{controller}"',
        ]
        if K is not None and sampled:
            lines += [
                f'# From the rate rule (docs/method.md, "The rate rule") for a {control_rate:g} Hz loop with '
                f"{delay} sample(s) of delay",
                f"# and {velocity} velocity: the gain rule's K1 (for this rate), K_i = min(50, 3 K1_i / max M_ii) and",
                "# K0_i = min(1, K1_i K_i / 2), scaled down together until the linearised sampled loop is damped",
                "# and its noise-driven torque small, on the inertia the loop meets; where K1 is then too small",
                "# to hold gravity, K0 = 1.25 max|G_i| - K1_i with the smallest z1_scale the loop allows.",
                "# What limits each K1: " + ", ".join(f"{nm} {why}" for nm, why in zip(names, limited)),
                f"K = {_vec(K)}   # [1/s]",
                f"K1 = {_vec(K1)}   # [N m] or [N]",
                f"K0 = {_vec(K0)}   # [N m] or [N]: the coefficient of tanh(z1 / z1_scale), the paper's 1",
                f"z1_scale = {_vec(S0)}   # [rad] or [m], the paper's 1",
            ]
        elif K is not None:
            lines += [
                '# From the gain rule (docs/method.md, "The gain rule"): K1_i = max(min(0.5 effort_i, 250 M_ii),',
                "# 1.25 max|G_i| - 1) and K_i = min(50, 3 K1_i / max M_ii), on this robot along this reference;",
                "# lowered where the network's budget, effort - K0 - K1, would hold f_d = M q_d'' + C q_d' + G",
                "# along the reference within less than 80 % of it (not below a tenth of the rule's K1: the",
                "# feedback inside the network's term holds the arm against gravity too).",
                "# What limits each K1: " + ", ".join(f"{nm} {why}" for nm, why in zip(names, limited)),
                f"K = {_vec(K)}   # [1/s]",
                f"K1 = {_vec(K1)}   # [N m] or [N]",
            ]
        if mu is not None:
            lines += [
                "# No effort limit in the URDF for "
                + ", ".join(names[i] for i in no_effort)
                + ": their budget is 1 + K1 (set it to the actuator's); the others' is effort - 1 - K1.",
                f"mu_plus = {_vec(mu)}   # [N m] or [N]",
                f"mu_minus = {_vec(-mu)}",
            ]
        else:
            lines += ["# mu_plus and mu_minus are left out: the bounds are the URDF's effort limits."]
        if controller in ("state_feedback", "output_feedback"):
            lines += [
                "",
                "[network]",
                "# The default design: centres along one period of the reference, learning rate 1.25 /s, no leak,",
                "# and a feedback on z2 inside the network's bounded term that holds the path while it learns.",
                'design = "tracking"',
            ]
        if controller == "output_feedback":
            if rho is not None:
                lines += ["", "[observer]", "lambda1 = 2.0", f"rho = {_vec(rho)}   # [s]: chosen by the rate rule"]
            else:
                lines += ["", "[observer]", "lambda1 = 2.0   # rho is left out: chosen by the gain rule"]
        lines += [
            "",
            "[simulation]",
            f"duration = {run_s:g}   # [s]; let the network learn for 120 s before judging it",
            f"accuracy = {DEFAULT_ACCURACY:g}   # [rad] or [m]: max |q - q_exact|; sets the engine's rtol and atol",
        ]
        if sampled:
            lines += [
                f"output_dt = {1.0 / control_rate!r}   # [s]: every sample (the chatter metric needs them)",
                'mode = "sampled"',
                f"control_rate = {control_rate:g}   # [Hz]",
                f'velocity = "{velocity}"',
                f"delay_samples = {delay}   # the measurement reaches the controller this many periods late",
                "# The measurements: set both to your robot's (the rate rule sizes the gains for them).",
                f"noise_q = {SAMPLED_NOISE_Q:g}   # [rad] or [m] RMS encoder noise",
                f"quantization_q = {SAMPLED_QUANTUM:g}   # [rad] or [m] encoder resolution (2 pi / 2^17)",
                "",
            ]
        else:
            lines += ["output_dt = 0.01   # [s]", ""]
        return "\n".join(lines)

    where = out.resolve()

    def setup_of(raw: dict):
        try:
            return build(validate_scenario(raw, where), where, meshes_required=False)  # meshes: the run says
        except ArmboundError as exc:
            raise StarterError(f"{target}: no gains file runs on it as init writes them: {exc}") from None

    # first K and K1 by the rule (left out, the build chooses them; placeholder budgets where the
    # URDF gives no effort), then the file with them written out
    def first_setup():
        raw = tomllib.loads(text())
        if no_effort:
            raw["controller"]["mu_plus"], raw["controller"]["mu_minus"] = [1.0] * n, [-1.0] * n
        return setup_of(raw)

    if cartesian:
        side = SIDE
        for halving in range(SIDE_HALVINGS + 1):
            reference_lines[:] = cartesian_lines(side)
            try:
                setup = first_setup()
                break
            except StarterError as exc:
                if "reference" not in str(exc) or halving == SIDE_HALVINGS:
                    raise StarterError(
                        f"{target}: init --cartesian found no closed path of frame {frame!r} down to "
                        f"{side:g} m a side that the inverse kinematics reaches: {exc}"
                    ) from None
                side *= 0.5
    else:
        setup = first_setup()
    g = setup.controller.gains
    K, K1, K0, S0 = (np.asarray(v, float) for v in (g.K, g.K1, g.K0, g.z1_scale))
    from ..sim.rates import rule_gains, sampled_loop

    lam = 2.0 if controller == "output_feedback" else None
    loop = sampled_loop(setup.simulation, controller) if sampled else None
    rate = control_rate if sampled else None
    rule = rule_gains(setup.plant, setup.controller.reference, run_s, rate, lam, None, loop)
    if rule.too_light:
        assert loop is not None and rate is not None
        coupled = float("nan")
        if any(np.isnan(r) for r in rule.too_light.values()):
            coupled = _coupled_rate(setup, run_s, rate, lam, loop)

        def why(r: float) -> str:
            if np.isnan(r):
                held = (
                    f"it would hold at {coupled:.4g} Hz"
                    if np.isfinite(coupled)
                    else f"at no rate up to {rate * COUPLED_RATE_STEP**COUPLED_RATE_STEPS:.4g} Hz"
                )
                return f"the coupled loop keeps its K1 too small; {held}"
            return f"it would hold at {r:.4g} Hz" if np.isfinite(r) else "at no rate up to 100 kHz"

        worst = ", ".join(f"{j!r} ({why(r)})" for j, r in rule.too_light.items())
        lowest = max((coupled if np.isnan(r) else r for r in rule.too_light.values()), default=float("inf"))
        raise StarterError(
            f"{target}: at {control_rate:g} Hz no gain satisfies the rate rule and holds the arm against gravity "
            f"on joint {worst}: the joint is too light for that rate"
            + (f"; give --control-rate {lowest:.4g} or more" if np.isfinite(lowest) else "")
        )
    if not sampled and controller in ("state_feedback", "output_feedback"):
        K1, K, rule = _budget_room(setup, run_s, K, K1, K0, rule)
    mu = None
    if no_effort:
        effort = plant.effort_limit
        from ..control.base import budgets_for

        mu = np.where(np.isfinite(effort) & (effort > 0), budgets_for(K1, -effort, effort, K0)[0], K0 + K1)
    obs = getattr(setup.controller, "observer", None)
    rho = obs.rho_per_joint(n) if (sampled and obs is not None) else None
    final = text(K, K1, mu, rule.limited_by, K0, rho, S0)
    return StarterFile(final, setup_of(tomllib.loads(final)))


def _text_of(make: Callable[P, StarterFile]) -> Callable[P, str]:
    """``make`` returning the file's text alone (the same parameters)."""

    @functools.wraps(make)
    def text(*args: P.args, **kwargs: P.kwargs) -> str:
        return make(*args, **kwargs).text

    return text


#: The text of :func:`starter_file`'s gains file (its parameters).
gains_file = _text_of(starter_file)


def _budget_room(setup, duration: float, K, K1, K0, rule):
    """``(K1, K, rule)`` with each learning joint's K1 lowered, where the rule's leaves its network
    budget (effort - K0 - K1) too small for f_d along the reference, to the largest K1 that holds
    f_d within :data:`armbound.sim.rates.BUDGET_FILL` of it, but not below a floor: the feedback
    must still hold the arm against gravity until the network has learned it. With the tracking
    design's feedback inside the network's term (k_f > 0) that term holds it too, up to the
    budget, so the floor is a tenth of the rule's K1; without it, ``max |G| - K0``. K follows the
    gain rule's ``min(50, 3 K1 / max M_ii)``; a joint still short is left to the run's budget
    check, which names it (:func:`armbound.sim.rates.check_budgets`)."""
    import dataclasses

    from ..sim.rates import BUDGET_FILL, K_MAX, K_RATIO, along_reference, desired_term, fitting_k1

    plant, ref = setup.plant, setup.controller.reference
    effort = np.asarray(plant.effort_limit, dtype=float)
    has = np.isfinite(effort) & (effort > 0)
    if not has.any():
        return K1, K, rule
    f_d = desired_term(plant, ref, duration)
    along = along_reference(plant, ref, duration)
    fit = fitting_k1(f_d, -effort, effort, K0, BUDGET_FILL)
    net = setup.controller.network
    inner = net is not None and net.feedback is not None and bool(np.any(net.feedback))
    floor = 0.1 * K1 if inner else np.maximum(along.g_max - K0, 0.0)
    new = np.where(has & (fit < K1), np.maximum(fit, floor), K1)
    new = np.minimum(new, K1)
    lowered = new < K1
    if not lowered.any():
        return K1, K, rule
    K = np.where(lowered, np.minimum(K_MAX, K_RATIO * new / along.m_max), K)
    limited = ["network budget" if lowered[i] else w for i, w in enumerate(rule.limited_by)]
    return new, K, dataclasses.replace(rule, K1=new, K=K, limited_by=limited)


def inspect_text(target: str) -> str:
    """What ``armbound inspect`` prints: the joints, their limits and link masses, and the gains
    and bounds the file ``armbound init`` writes would give."""
    t = resolve_target(target)
    try:  # the robot as the file init writes sees it, and that file's gains
        setup, why = starter_file(target).setup, None
        plant = setup.plant
    except StarterError as exc:  # the robot alone, and why init refuses it
        setup, why = None, exc
        plant = load_plant(t)
    model = plant.model
    lines = [f"{t.label}: {t.urdf}" + (f" ({t.note})" if t.note else "")]
    lines.append(f"locked by default: {', '.join(t.lock) if t.lock else 'none'}")
    lines.append("")
    head = f"{'joint':<24} {'type':<10} {'lower':>9} {'upper':>9} {'velocity':>9} {'effort':>8} {'link mass':>10}"
    lines.append(head)
    lines.append(f"{'':<24} {'':<10} {'[rad|m]':>9} {'[rad|m]':>9} {'[/s]':>9} {'[N m|N]':>8} {'[kg]':>10}")
    for i, name in enumerate(plant.joint_names):
        jid = model.getJointId(name)
        kind = "continuous" if plant.continuous[i] else ("prismatic" if plant.joint_units[i] == "m" else "revolute")
        mass = float(model.inertias[jid].mass)
        lines.append(
            f"{name:<24} {kind:<10} {plant.lower[i]:>9.4g} {plant.upper[i]:>9.4g} "
            f"{plant.velocity_limit[i]:>9.4g} {plant.effort_limit[i]:>8.4g} {mass:>10.4g}"
        )
    total = sum(float(model.inertias[j].mass) for j in range(1, model.njoints))
    lines.append(f"moving mass: {total:.4g} kg")
    if setup is None:
        lines.append(f"armbound init: {why}")
        return "\n".join(lines)
    g = setup.controller.gains
    lines += [
        "",
        "the gains file `armbound init` writes (state feedback) gives:",
        f"{'joint':<24} {'K [1/s]':>9} {'K1':>9} {'bound -':>10} {'bound +':>10}",
    ]
    for i, name in enumerate(plant.joint_names):
        lines.append(f"{name:<24} {g.K[i]:>9.4g} {g.K1[i]:>9.4g} {g.torque_lower[i]:>10.4g} {g.torque_upper[i]:>10.4g}")
    return "\n".join(lines)


def frames_text(target: str, q=None) -> str:
    """What ``armbound inspect ROBOT --frames`` prints: every frame of the robot (its joints
    locked as init locks them) with its world position [m] and roll-pitch-yaw [rad] (R = Rz(yaw)
    Ry(pitch) Rx(roll)) at the pose ``q`` [rad] / [m] (default: the start of init's reference),
    and the frame init takes as the end effector."""
    import pinocchio as pin

    t = resolve_target(target)
    plant = load_plant(t)
    n = plant.n
    if q is None:
        pose, where = _reference(plant)[0], "the start of the reference `armbound init` writes"
    else:
        pose = np.asarray(q, dtype=float)
        if pose.shape != (n,):
            raise StarterError(
                f"--q: has {pose.size} values, {t.label} has {n} joints ({', '.join(plant.joint_names)})"
            )
        for i, name in enumerate(plant.joint_names):
            if not (np.isfinite(pose[i]) and plant.lower[i] <= pose[i] <= plant.upper[i]):
                raise StarterError(
                    f"--q: {pose[i]:g} for joint {name!r} is outside its limits "
                    f"[{plant.lower[i]:g}, {plant.upper[i]:g}]"
                )
        where = "--q"
    model, data = plant.model, plant.data
    pin.framesForwardKinematics(model, data, pose)
    ee = end_effector(plant)
    w = max(24, *(len(f.name) for f in model.frames))
    lines = [
        f"{t.label}: frames at q = {_vec(pose)} ({where})",
        f"joints, in order: {', '.join(plant.joint_names)}",
        "",
        f"{'frame':<{w}} {'type':<11} {'x':>9} {'y':>9} {'z':>9}  {'roll':>8} {'pitch':>8} {'yaw':>8}",
        f"{'':<{w}} {'':<11} {'[m]':>9} {'[m]':>9} {'[m]':>9}  {'[rad]':>8} {'[rad]':>8} {'[rad]':>8}",
    ]
    for k, f in enumerate(model.frames):
        if f.name in ("universe", "root_joint"):
            continue
        m = data.oMf[k]
        p, rpy = m.translation, pin.rpy.matrixToRpy(m.rotation)
        kind = str(f.type).rsplit(".", 1)[-1].lower()
        mark = "  <- end effector" if f.name == ee else ""
        lines.append(
            f"{f.name:<{w}} {kind:<11} {p[0]:>9.4f} {p[1]:>9.4f} {p[2]:>9.4f}  "
            f"{rpy[0]:>8.4f} {rpy[1]:>8.4f} {rpy[2]:>8.4f}{mark}"
        )
    lines += [
        "",
        f"end effector (`armbound init {target} --cartesian` uses it): {ee}, the frame carried by the last "
        "joint farthest from it",
    ]
    return "\n".join(lines)


def robots_text() -> str:
    """What ``armbound robots`` prints: each robot of example-robot-data, what armbound drives
    and what must be locked, or why it cannot be driven."""
    from ..sim.robots import describe, known_robots

    ok, no = [], []
    for name in known_robots():
        info = describe(name)
        if info.problem is None:
            lock = ", ".join(info.lock) if info.lock else "-"
            ok.append(f"{name:<28} {len(info.controlled):>6}  {lock}" + (f"  ({info.note})" if info.note else ""))
        else:
            no.append(f"{name:<28} {info.problem}")
    return "\n".join([f"{'robot':<28} {'joints':>6}  must be locked", *ok, "", "cannot be driven:", *no])
