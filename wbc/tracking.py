"""Following a hand path with the controller, reactively or by tracking an offline plan (method.md 14).

``PathTracker`` is a ``wbc.loop.TickController``: each tick it sets the task targets at the state's time t,
with their rates as feed-forward, so the step asks for the target's motion over the coming period and the
command lands on the target at t + dt (method.md 10), and runs ``Controller.tick``. Its tasks:

- the hand's ``FrameTask`` (position) toward the path, with the path velocity as feed-forward;
- plan mode: a joint-reference ``PostureTask`` over the hand's chain toward q_plan(t), with q̇_plan(t) as
  feed-forward; the ``EllipsoidAlignmentTask`` as a weak correction (``correction_share`` of its weights).
  Both are light beside the hand: 0.3 rad² of reference weight makes a 0.2 rad departure from the plan cost
  what ~3.5 mm of hand error does, so where a clearance damper or limit blocks the plan's motion the arm leaves
  the plan, not the path (bench, perfect plant: reference 1.0 and correction 0.1 left two paths at 3.7 and
  9.7 mm p95; 0.3 and 0.03 keep all ten within 1.9 mm p95 and 2.3 mm max, S p05 within 0.01 of before);
- reactive mode: the alignment task at full weight, its direction the path axis blended with a preview of the
  next axes (``preview`` of them, ``preview_step`` apart);
- a posture holding every other joint at the start configuration, the base held (a heavy posture on the
  base joints), and joint-velocity damping.

Limits, obstacles and self-collision are the controller's constraints (``standard_constraints``).
``track`` runs a tracker on a perfect plant (q ← command.q) or a backend and records what the bench and the
scenarios report: the hand's error to the path, S against the path axis and the anisotropy (method.md 7),
the controller's counters.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wbc.analysis.similarity import major_axis, similarity_index
from wbc.backends.backend import Backend
from wbc.controller import Controller
from wbc.controller_config import ControllerConfig, standard_constraints
from wbc.errors import InputError
from wbc.fields import integer, number
from wbc.paths import PathSamples
from wbc.planner import Plan
from wbc.robot import Chain, RobotModel
from wbc.state import Command, RobotState
from wbc.tasks import DampingTask, EllipsoidAlignmentTask, FrameTask, PostureTask

MODES = ("plan", "reactive")


# The orientation weight of a hand that holds its orientation, per rad², as a share of its position weight per
# m²: 0.1 rad weighs as 1 mm. A tenth instead fixed the 5-joint arms so that the cup lift stalled 2.5 cm short.
ORIENTATION_SHARE = 0.01


@dataclass(frozen=True)
class TrackingConfig:
    """The tracker's task parameters (module docstring): weights in 1/unit², gains per tick.

    hand_weight, hand_gain: the hand's position task. reference_weight, reference_gain: the joint-reference
    task (plan mode). axis_weight, elongation_weight, rho_target: the alignment task. correction_share: the
    alignment task's weight factor in plan mode. preview, preview_step (s): the reactive mode's axis preview.
    posture_weight, posture_gain: the other joints' posture. base_weight: the base hold. damping: weight of
    the joint-velocity damping.
    """

    hand_weight: float = 1e3
    hand_gain: float = 0.1
    reference_weight: float = 0.3
    reference_gain: float = 0.1
    axis_weight: float = 1.0
    elongation_weight: float = 1.0
    rho_target: float = 0.7
    correction_share: float = 0.03
    preview: int = 5
    preview_step: float = 0.05
    posture_weight: float = 1e-3
    posture_gain: float = 0.05
    base_weight: float = 1e4
    damping: float = 0.3

    def __post_init__(self) -> None:
        for name in ("hand_weight", "reference_weight", "axis_weight", "elongation_weight", "posture_weight",
                     "base_weight", "damping"):
            number(getattr(self, name), name, at_least=0, error=InputError)
        for name in ("hand_gain", "reference_gain", "posture_gain", "correction_share"):
            number(getattr(self, name), name, at_least=0, at_most=1, error=InputError)
        number(self.rho_target, "rho_target", above=0, at_most=1, error=InputError)
        number(self.preview_step, "preview_step", above=0, error=InputError)
        integer(self.preview, "preview", at_least=0, error=InputError)


class HandFollower:
    """The tasks of one hand following a path (module docstring): its position ``FrameTask`` toward p(t) with
    ṗ(t) as feed-forward, its ``EllipsoidAlignmentTask`` toward the path axis, and with a ``plan`` the
    joint-reference ``PostureTask`` over the hand's hip + arm chain toward q_plan(t) with q̇_plan(t) as
    feed-forward (the alignment task then at ``correction_share`` of its weights). ``tasks`` lists them for a
    controller; ``set_targets(t)`` moves them to time t (s) on the path. ``hold_orientation``: the hand also
    keeps its orientation of the moment it is built (``ORIENTATION_SHARE`` of the position weight, per rad²;
    a hand carrying an object keeps it upright), else its orientation is free."""

    def __init__(self, robot: RobotModel, side: str, path: PathSamples, plan: Plan | None = None,
                 config: TrackingConfig | None = None, hold_orientation: bool = False) -> None:
        if plan is not None and plan.side != side:
            raise InputError(f"plan.side = {plan.side!r}: the tracker's hand is {side!r}")
        self.robot, self.side, self.path, self.plan = robot, side, path, plan
        self.config = config = config or TrackingConfig()
        if hold_orientation:
            self.hand = FrameTask(robot, robot.hand_frame(side), position_weight=config.hand_weight,
                                  orientation_weight=ORIENTATION_SHARE * config.hand_weight, gain=config.hand_gain,
                                  name=f"FrameTask({side})")
            self.hand.set_target_from_configuration(robot)
        else:
            self.hand = FrameTask(robot, side, position_weight=config.hand_weight, orientation_weight=0.0,
                                  mode="position", gain=config.hand_gain, name=f"FrameTask({side})")
        share = config.correction_share if plan is not None else 1.0
        self.alignment = EllipsoidAlignmentTask(robot, side, axis_weight=share * config.axis_weight,
                                                elongation_weight=share * config.elongation_weight,
                                                rho_target=config.rho_target, gain=config.hand_gain)
        self.tasks: list = [self.hand, self.alignment]
        self.reference: PostureTask | None = None
        if plan is not None:
            chain = robot.chain_indices(side, Chain.HIP_ARM)
            self.reference = PostureTask(robot, weight=config.reference_weight, target=plan.q[0],
                                         joints=[robot.joint_names[i] for i in chain], gain=config.reference_gain,
                                         name=f"PostureTask(plan {side})")
            self.tasks.append(self.reference)

    def set_targets(self, t: float) -> None:
        """The tasks' targets at time t (s) on the path (before 0 and after its end: its ends, at rest)."""
        position, velocity, axis = self.path.at(t)
        self.hand.set_target(position, velocity=velocity)
        preview = None
        if self.plan is None and self.config.preview:
            preview = [self.path.at(t + k * self.config.preview_step)[2] for k in range(1, self.config.preview + 1)]
        self.alignment.set_direction(axis, preview)
        if self.reference is not None and self.plan is not None:
            q_plan, dq_plan = self.plan.at(t)
            self.reference.set_target(q_plan, velocity=dq_plan)


class PathTracker:
    """The hand ``side`` along ``path``, in plan mode when a ``plan`` is given, else reactive (module docstring).

    Args:
        robot: the model. path: the hand path (``wbc.paths.PathSamples``); plan: its ``wbc.planner.Plan``.
        q_start: (nq,) the configuration the other joints and the base are held at (default: the plan's
            first configuration, else the robot's home).
        scene: a ``wbc.scene.Scene`` for the obstacle and self-collision constraint, or None.
        controller_config: ``ControllerConfig``; config: ``TrackingConfig``.
    """

    def __init__(self, robot: RobotModel, side: str, path: PathSamples, plan: Plan | None = None,
                 q_start: np.ndarray | None = None, scene: object | None = None,
                 controller_config: ControllerConfig | None = None, config: TrackingConfig | None = None) -> None:
        self.robot, self.side, self.path, self.plan = robot, side, path, plan
        self.config = config = config or TrackingConfig()
        if q_start is None:
            q_start = plan.q[0] if plan is not None else robot.q_home
        self.q_start = robot.check_q(q_start, "q_start").copy()
        self.mode = "plan" if plan is not None else "reactive"
        self.follower = HandFollower(robot, side, path, plan, config)
        self.hand, self.alignment, self.reference = self.follower.hand, self.follower.alignment, self.follower.reference
        chain = robot.chain_indices(side, Chain.HIP_ARM)
        base = robot.group_indices.get("base", np.zeros(0, dtype=int))
        others = [robot.joint_names[i] for i in range(robot.nv) if i not in set(chain) | set(base)]
        self.posture = PostureTask(robot, weight=config.posture_weight, target=self.q_start, joints=others,
                                   gain=config.posture_gain, name="PostureTask(others)")
        tasks = [*self.follower.tasks, self.posture, DampingTask(robot, config.damping)]
        if base.size:
            tasks.append(PostureTask(robot, weight=config.base_weight, target=self.q_start,
                                     joints=[robot.joint_names[i] for i in base], gain=config.posture_gain,
                                     name="PostureTask(base)"))
        controller_config = controller_config or ControllerConfig()
        self.controller = Controller(robot, tasks, standard_constraints(robot, controller_config, scene),
                                     config=controller_config)
        self.dt = self.controller.dt
        self.start_time = 0.0  # the state time (s) at which the path starts; before it the path holds its start

    def set_targets(self, t: float) -> None:
        """Every task's target for time t (s)."""
        self.follower.set_targets(t)

    def tick(self, state: RobotState) -> Command:
        """Targets at the state's time on the path, then one controller tick (never raises)."""
        self.set_targets(state.t - self.start_time)
        return self.controller.tick(state)


@dataclass
class TrackingRecord:
    """What ``track`` records, per tick (T,): ``t`` s, ``hand`` (T, 3) and ``target`` (T, 3) m at the tick's
    state, ``s_index`` and ``anisotropy`` of the hand's hip + arm ellipsoid against the path axis, ``braking``
    flags; and the controller's counters at the end."""

    t: np.ndarray
    hand: np.ndarray
    target: np.ndarray
    s_index: np.ndarray
    anisotropy: np.ndarray
    braking: np.ndarray
    counters: dict[str, int] = field(default_factory=dict)

    @property
    def error(self) -> np.ndarray:
        """The hand's distance to the path at each tick (T,), m."""
        return np.linalg.norm(self.hand - self.target, axis=1)

    def metrics(self, corners: np.ndarray | None = None, window: float = 0.15) -> dict[str, float | int | None]:
        """The summary numbers of a run: S p05 / min / median, the anisotropy median, the tracking error p95 /
        max / rms (m), the minimum S within ``window`` s of each corner (None without corners), the counters."""
        error = self.error
        corner_min = None
        if corners is not None and len(corners):
            corner_min = float(min(self.s_index[np.abs(self.t - tc) <= window].min() for tc in corners))
        return {"s_index_p05": float(np.percentile(self.s_index, 5)), "s_index_min": float(self.s_index.min()),
                "s_index_median": float(np.median(self.s_index)),
                "anisotropy_median": float(np.median(self.anisotropy)),
                "tracking_p95_m": float(np.percentile(error, 95)), "tracking_max_m": float(error.max()),
                "tracking_rms_m": float(np.sqrt(np.mean(error**2))), "corner_s_min": corner_min,
                "qp_failures": int(self.counters.get("failures", 0)),
                "relaxed_ticks": int(self.counters.get("relaxed", 0)),
                "braking_ticks": int(self.braking.sum())}


def track(tracker: PathTracker, backend: Backend | None = None, duration: float | None = None,
          settle: float = 0.0) -> TrackingRecord:
    """Run ``tracker`` over its path (``duration`` s, default the path's) on a perfect plant (``backend``
    None: the next state is the command's q, dq at its time) or a connected ``backend`` (stepped as fast as
    possible; the caller places it at the tracker's start and enables it). ``settle`` s of holding the path's
    start come first (a physical plant sags under gravity when its servos switch on), not recorded."""
    robot, path, dt = tracker.robot, tracker.path, tracker.dt
    frame = robot.hand_frame(tracker.side)
    duration = path.duration if duration is None else duration
    first = round(settle / dt)
    tracker.start_time = first * dt
    t_rec, hand, target, s_index, aniso, braking = [], [], [], [], [], []
    state = RobotState(t=0.0, q=tracker.q_start.copy(), dq=np.zeros(robot.nv))
    for k in range(first + round(duration / dt) + 1):
        if backend is not None:
            backend.advance(k * dt)
            state = backend.read_state()
        command = tracker.tick(state)
        if k >= first:
            robot.update(state.q)
            t_path = state.t - tracker.start_time
            position, _, axis = path.at(t_path)
            ellipsoid = major_axis(robot.hand_jacobian(tracker.side)[:3], axis)
            t_rec.append(t_path)
            hand.append(robot.position(frame))
            target.append(position)
            s_index.append(similarity_index(axis, ellipsoid.direction))
            aniso.append(ellipsoid.anisotropy)
            braking.append(command.braking)
        if backend is not None:
            backend.send(command)
        else:
            state = RobotState(t=command.t, q=command.q, dq=command.dq)
    ctl = tracker.controller
    return TrackingRecord(np.array(t_rec), np.array(hand), np.array(target), np.array(s_index), np.array(aniso),
                          np.array(braking), {"failures": ctl.failures, "relaxed": ctl.relaxed, "ticks": ctl.ticks})
