"""One control tick: tasks + constraints → QP → Ruckig → Command (architecture.md, method.md 3, 5, 10).

``Controller(robot, tasks, constraints, dt, solver=...)``; ``tick(state) -> Command``. Per tick:

1. ``robot.update(state.q)``: one kinematics pass shared by every task and constraint;
2. ``QP.build`` + ``QP.solve``: the step Δq (nv,) minimising the task terms plus ε‖Δq‖²_W (W: Chan–Dubey
   joint-limit weights × obstacle weights, method.md 3, 5) under the constraints' bounds and rows;
3. Ruckig (``Smoother.follow``) from the previous command state toward the target velocity Δq/dt (passed
   through, so a moving target gives no stop-and-go), with per-DoF velocity, acceleration and jerk limits
   from robot.toml; its output is the command. The QP's acceleration and jerk boxes keep Δq a motion Ruckig
   can follow, and its brakeable position bound includes the jerk-limited stopping distance.

The base goes through Ruckig as two DoFs, its forward path length s and its yaw ψ, so the command is
non-holonomic by construction: dq_base = [v cos ψ, v sin ψ, ω] and wheel speeds follow from (v, ω).

What gives way, in order (``wbc.qp``): the tasks (costs) always; then, if the QP is infeasible, the
acceleration box ('acceleration', Ruckig still limits the command's acceleration), then the rows' and the
position box's demand to move ('hold': Δq = 0 is allowed, which is always feasible). Position limits,
obstacle and self-collision stop distances, wheel speeds and the non-holonomic row never give way. If the
solver still fails (non-finite data, an iteration or time cap), the command brakes: Ruckig's jerk-limited stop
from the current command state, the stop the filters below accepted on the previous tick. Any exception
inside the tick (an ``InputError`` from a NaN target, a Ruckig error) brakes the same way. Every such tick is
flagged in ``diagnostics`` and counted.

Hard limits on the command (``Smoother.follow``): a joint whose time-optimal stop would leave its position
limits brakes, and so do the joints of any obstacle or self-collision pair whose stop would come within its
stop distance (``ObstacleConstraint.stop_check``, the guard), so the Ruckig output never crosses a limit it
started inside nor a stop distance it started outside. The smoother's forward and yaw limits lie inside the
wheels' limit (``base_speed_limits``), so the command's wheel speeds never exceed it.

Configuration is data: ``ControllerConfig`` (``wbc.controller_config``). ``reset()`` returns the controller to
its just-built state, so runs are repeatable and cheap.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from wbc.analysis.extended import conventional_and_proposed
from wbc.analysis.similarity import major_axis, similarity_index
from wbc.base_coordinates import BaseCoordinates
from wbc.constraints.constraint import Constraint
from wbc.constraints.nonholonomic import NonHolonomicBase
from wbc.controller_config import ControllerConfig
from wbc.differential_drive import wheel_speeds
from wbc.errors import ConfigError, WbcError
from wbc.qp import QP, RELAX_LEVELS
from wbc.robot import RobotModel
from wbc.smoothing import Smoother
from wbc.state import Command, RobotState
from wbc.tasks.task import Task


class SolveError(WbcError, RuntimeError):
    """The QP had no acceptable solution this tick (status text in the message)."""


class Controller:
    """The whole-body controller (module docstring).

    Args:
        robot: the model. tasks, constraints: lists, mutable between ticks (``controller.tasks`` etc.);
            tasks' targets and weights may change between ticks too.
        dt, solver: override the config's values when given. config: ``ControllerConfig``.

    Raises ``ConfigError`` if the robot has a three-joint wheeled base and no ``NonHolonomicBase`` among the
    constraints: the smoother moves the base along its heading only, so the row is what keeps the QP's base step
    one the command can carry out.

    Counters: ``ticks``, ``failures`` (braking ticks), ``relaxed`` (ticks that needed a relaxed QP),
    ``held`` (DoF-ticks braked by the smoother's filters), ``floored`` (ticks with a row floored at what the
    box can deliver, ``wbc.qp``), ``guarded`` (ticks on which the obstacle stop check braked DoFs).
    """

    def __init__(self, robot: RobotModel, tasks: Sequence[Task], constraints: Sequence[Constraint],
                 dt: float | None = None, solver: str | None = None, config: ControllerConfig | None = None) -> None:
        config = config or ControllerConfig()
        overrides = {k: v for k, v in (("dt", dt), ("solver", solver)) if v is not None}
        self.config = replace(config, **overrides) if overrides else config
        self.robot = robot
        self.tasks = list(tasks)
        self.constraints = list(constraints)
        self.dt = self.config.dt
        self.coordinates = BaseCoordinates(robot)
        if self.coordinates.base is not None and not any(isinstance(c, NonHolonomicBase) for c in self.constraints):
            # The smoother moves the base along its heading only (``wbc.base_coordinates``): without the row, a
            # sideways step of the QP would be dropped from the command without a word.
            raise ConfigError("Controller: the robot has a wheeled base (robot.toml base = [x, y, yaw]) but the "
                              "constraints have no NonHolonomicBase, so the QP could ask for sideways base steps "
                              "the base cannot make; add wbc.constraints.NonHolonomicBase(robot)")
        coords = self.coordinates
        self._base, self._joints, self._offset = coords.base, coords.joints, coords.offset
        lim = robot.limits
        self._q_min, self._q_max = lim.q_min[self._joints], lim.q_max[self._joints]
        self.smoother = Smoother(self.dt, *coords.limits(robot))
        n = self.smoother.n
        self._lower, self._upper = np.full(n, -np.inf), np.full(n, np.inf)
        self._target = np.empty(n)
        # The joints' entries of the reused buffers, and the base geometry of the wheel speeds (every tick).
        self._lower_joints, self._upper_joints = self._lower[self._offset:], self._upper[self._offset:]
        self._geometry = robot.description.base
        self.qp = QP(robot.nv, self.config.solver, self.config.regularization, self.config.metric_cap,
                     self.config.tolerance, self._gain_cap(), self.config.solve_time_limit)
        self.reset()

    # -- run control -------------------------------------------------------------------------------

    def _gain_cap(self) -> float | None:
        rate = self.config.max_task_rate
        return None if math.isinf(rate) else rate * self.dt

    def reset(self) -> None:
        """Forget the run: smoother state, constraint histories, counters, solver workspace."""
        self._started = False
        self._path = 0.0
        self.ticks = self.failures = self.relaxed = self.held = self.floored = self.guarded = 0
        self.qp = QP(self.robot.nv, self.config.solver, self.config.regularization, self.config.metric_cap,
                     self.config.tolerance, self._gain_cap(), self.config.solve_time_limit)
        for con in self.constraints:
            con.reset()

    def _start(self, q: np.ndarray, dq: np.ndarray) -> None:
        z, v = self.coordinates.to_smoother(q, dq, self._path)
        self.smoother.reset(z, v)
        self._started = True
        for con in self.constraints:  # the start velocity anchors the acceleration and jerk boxes
            con.observe(dq * self.dt)

    # -- the tick ----------------------------------------------------------------------------------

    def tick(self, state: RobotState) -> Command:
        """One control step from ``state`` (q, dq measured at ``state.t``); never raises."""
        start = time.perf_counter()
        self.ticks += 1
        diagnostics: dict[str, Any] = {"flags": []}
        q = None
        try:
            q = self.robot.check_q(state.q, "state.q")
            if not self._started:
                dq = np.asarray(state.dq, dtype=float)
                self._start(q, dq if dq.shape == q.shape and np.all(np.isfinite(dq)) else np.zeros_like(q))
            self.robot.update_checked(q)  # q was validated just above
            result = self._solve(diagnostics)
            command = self._command(q, result.x, state.t, braking=False)
        except Exception as exc:  # a tick must always return a command: brake and report
            self.failures += 1
            diagnostics["flags"].append("braking")
            diagnostics["error"] = f"{type(exc).__name__}: {exc}"
            command = self._brake(q, state)
        else:
            every = self.config.diagnostics_every
            if every and (self.ticks - 1) % every == 0:
                try:
                    self._diagnose(diagnostics, q, result.x)
                except Exception as exc:  # the command stands: diagnostics never brake the robot
                    diagnostics["diagnostics_error"] = f"{type(exc).__name__}: {exc}"
        # A dict literal: cheaper than update() with keywords.
        diagnostics |= {"ok": not command.braking, "ticks": self.ticks, "failures": self.failures,
                        "relaxed": self.relaxed, "held": self.held, "floored": self.floored, "guarded": self.guarded,
                        "tick_time_us": 1e6 * (time.perf_counter() - start)}
        command.diagnostics = diagnostics
        return command

    def _solve(self, diagnostics: dict[str, Any]):
        qp = self.qp
        qp.build(self.robot, self.tasks, self.constraints, self.dt)
        result = qp.solve()
        solve_time = result.solve_time
        if not result.ok and self.config.relax_on_infeasible:
            self.relaxed += 1
            for relax in RELAX_LEVELS:
                diagnostics["flags"].append(f"relaxed_{relax}")
                qp.build(self.robot, self.tasks, self.constraints, self.dt, relax=relax)
                result = qp.solve(exact=True)
                solve_time += result.solve_time
                if result.ok:
                    break
        if qp.floored:
            self.floored += 1
            diagnostics["floored_rows"] = qp.floored
        diagnostics |= {"qp_status": result.status, "solve_time_us": 1e6 * solve_time, "violation": result.violation}
        if not result.ok:
            raise SolveError(result.status)
        return result

    def _command(self, q: np.ndarray, step: np.ndarray, t: float, braking: bool) -> Command:
        """Smooth the step (or brake if ``braking``) and build the command; tells the constraints."""
        sm, base = self.smoother, self._base
        yaw_before = float(sm.position[1]) if base is not None else 0.0
        if braking:
            sm.brake()
        else:
            # Never further beyond a limit than the measured q already is (a start outside the limits).
            qj = q[self._joints]
            np.minimum(self._q_min, qj, out=self._lower_joints)
            np.maximum(self._q_max, qj, out=self._upper_joints)
            target = self.coordinates.target_velocity(q, step, self.dt, self._target)
            stopped = sm.follow(target, self._lower, self._upper, self._stop_guard if self._guards else None)
            self.held += np.count_nonzero(stopped)  # a third of the cost of stopped.any()
        position, velocity = sm.position, sm.velocity
        q_cmd, dq_cmd = self.coordinates.to_q(q, position, velocity, yaw_before, self._path)
        if base is None:
            wheels = np.zeros(2)
        else:
            self._path = float(position[0])
            wheels = wheel_speeds(float(velocity[0]), float(velocity[1]), self._geometry)
        step_cmd = dq_cmd * self.dt
        for con in self.constraints:
            con.observe(step_cmd)
        return Command(t=_finite_time(t) + self.dt, q=q_cmd, dq=dq_cmd, wheel_speeds=wheels, braking=braking)

    @property
    def _guards(self) -> list[Constraint]:
        """The constraints with a stop check (``ObstacleConstraint.stop_pairs`` and ``stop_check``)."""
        return [con for con in self.constraints if hasattr(con, "stop_pairs")]

    def _stop_guard(self, smoother: Smoother, start: np.ndarray) -> np.ndarray | None:
        """The smoother's guard (``wbc.smoothing``): the DoFs (mask (n,)) to brake so that every stop check
        accepts the time-optimal stop from the smoother's state, None if they all do. The checks work from the
        measured q, so the joints' displacements are taken from it (the base's path from ``start`` (n,), the
        previous command). The stop's excursions lie in a box, first the cheap one of ``stop_reach`` (a bound on
        each DoF's travel), then, for what that leaves, the stop's exact extrema (the base's path still by its
        travel, ``BaseCoordinates.stop_box``); the pairs no box clears are checked at samples of the stop."""
        start = start.copy()
        q = self.robot.q
        start[self._offset:] = q[self._joints]
        position, reach = smoother.position, smoother.stop_reach()
        unclear = self._unclear_pairs(q, start, position, position - reach, position + reach, reach)
        if unclear:
            unclear = self._unclear_pairs(q, start, position, *smoother.stop_extrema(), reach)
        if not unclear:
            return None
        path = q + self.coordinates.joint_path(q, smoother.stop_path() - start)
        joints = None
        for con, pairs in unclear:
            mask = con.stop_check(self.robot, path, pairs)
            if mask is not None:
                joints = mask if joints is None else joints | mask
        if joints is None:
            return None
        self.guarded += 1
        brake = np.zeros(smoother.n, dtype=bool)
        brake[self.coordinates.dof_of_joint[joints]] = True
        return brake

    def _unclear_pairs(self, q: np.ndarray, start: np.ndarray, position: np.ndarray, lowest: np.ndarray,
                       highest: np.ndarray, travel: np.ndarray) -> list[tuple[Constraint, np.ndarray]]:
        """The guards with pairs that the box of a stop (``BaseCoordinates.stop_box``, the same arguments) does not
        clear, each with those pairs (``ObstacleConstraint.stop_pairs``)."""
        low, high = self.coordinates.stop_box(q, start, position, lowest, highest, travel)
        unclear = [(con, con.stop_pairs(self.robot, low, high)) for con in self._guards]
        return [(con, pairs) for con, pairs in unclear if pairs.size]

    def _brake(self, q: np.ndarray | None, state: RobotState) -> Command:
        if q is None:  # the state itself is unusable: continue from the last command (or the model's q)
            q = self._last_q() if self._started else self.robot.q.copy()
        if not self._started:
            self._start(q, np.zeros_like(q))
        try:
            return self._command(q, np.zeros(self.robot.nv), _finite_time(state.t), braking=True)
        except Exception:  # Ruckig itself failed: hold the last command at rest
            self.smoother.reset(self.smoother.position)
            return Command(t=_finite_time(state.t) + self.dt, q=self._last_q(), dq=np.zeros(self.robot.nv),
                           braking=True)

    def _last_q(self) -> np.ndarray:
        """The configuration the smoother is at, with the base pose of the model."""
        q = self.robot.q.copy()
        q[self._joints] = self.smoother.position[self._offset:]
        return q

    # -- diagnostics -------------------------------------------------------------------------------

    def _diagnose(self, out: dict[str, Any], q: np.ndarray, step: np.ndarray) -> None:
        """Run by ``tick`` every ``diagnostics_every`` ticks (they cost more than the QP): task error norms, the
        names of the binding bounds and rows, conventional and extended manipulability of both hands (method.md
        2, 6), the similarity index and anisotropy of every task with a ``direction`` and a ``side`` (method.md 7)."""
        robot = self.robot
        # math.hypot scales its arguments: the norm of a 1e300 m error does not overflow
        out["task_errors"] = {t.name: math.hypot(*t.compute_error(robot).tolist()) for t in self.tasks}
        out["active_constraints"] = self.qp.active(step, robot.joint_names)
        lim = robot.limits
        scene_rows = self._obstacle_distances()
        manip: dict[str, Any] = {}
        penalty = self.config.penalty.parameters()
        for side in ("left", "right"):
            idx = robot.chain_indices(side, self.config.chain)
            J = robot.hand_jacobian(side, self.config.chain)
            d, dJ = (None, None) if scene_rows is None else (scene_rows[0], scene_rows[1][:, idx])
            m = conventional_and_proposed(J, q[idx], lim.q_min[idx], lim.q_max[idx], d, dJ, penalty)
            manip[side] = {"conventional": m["conventional"]["manipulability"],
                           "extended": m["proposed"]["manipulability"],
                           "conventional_translational": m["conventional_translational"]["manipulability"],
                           "extended_translational": m["proposed_translational"]["manipulability"]}
        out["manipulability"] = manip
        similarity = {}
        for task in self.tasks:
            direction = getattr(task, "direction", None)
            side = getattr(task, "side", None)
            if direction is None or side not in ("left", "right"):
                continue
            axis = major_axis(robot.hand_jacobian(side, self.config.chain)[:3], direction)
            similarity[task.name] = {"S": similarity_index(direction, axis.direction),
                                     "anisotropy": axis.anisotropy, "tie": axis.tie}
        if similarity:
            out["similarity"] = similarity

    def _obstacle_distances(self) -> tuple[np.ndarray, np.ndarray] | None:
        for con in self.constraints:
            if hasattr(con, "distances") and hasattr(con, "pairs"):
                query = con.distances(self.robot)
                active = np.intersect1d(query.active, con.pairs)
                out = (query.distance[active].copy(), query.jacobian[active].copy())
                return out
        return None


def _finite_time(t: float) -> float:
    return float(t) if np.isfinite(t) else 0.0
