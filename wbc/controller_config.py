"""The controller's parameters as data, and the constraint set they describe (architecture.md).

``ControllerConfig`` (with the nested ``JointLimitConfig`` and ``ObstacleConfig``) loads from a dict or TOML;
errors name the field. ``standard_constraints`` builds the constraints a config asks for.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from wbc.analysis.penalties import PenaltyParameters
from wbc.constraints.constraint import Constraint
from wbc.constraints.joint_limits import JointLimitConstraint
from wbc.constraints.nonholonomic import NonHolonomicBase
from wbc.constraints.obstacles import ObstacleConstraint
from wbc.constraints.obstacles import check_parameters as check_obstacle_parameters
from wbc.constraints.velocity import AccelerationLimit, VelocityLimit
from wbc.errors import ConfigError
from wbc.fields import dataclass_from_mapping, integer, number, read_toml
from wbc.robot import Chain, RobotModel
from wbc.solvers import SOLVERS


def _check(ok: bool, field_name: str, value: object, expected: str) -> None:
    if not ok:
        raise ConfigError(f"{field_name} = {value!r}: expected {expected}")


@dataclass
class JointLimitConfig:
    """``JointLimitConstraint`` parameters: margin (rad), braking fraction of a_max, Chan–Dubey weighting."""

    margin: float = 0.01
    braking: float = 0.5
    weighting: bool = True

    def __post_init__(self) -> None:
        number(self.margin, "margin", at_least=0)
        number(self.braking, "braking", above=0, at_most=1)


@dataclass
class ObstacleConfig:
    """``ObstacleConstraint`` parameters (method.md 10): d_i, d_s, lag margin in m, gain ξ in m/s, braking
    deceleration (m/s²) and jerk (m/s³) of an approach, the share of the acceleration box's deceleration along
    ∂d/∂q a row counts on (``capacity_share``), the fastest approach speed (m/s)."""

    influence_distance: float = 0.10
    stop_distance: float = 0.02
    gain: float = 0.5
    lag_margin: float = 0.015
    deceleration: float = 0.5
    jerk: float = 5.0
    capacity_share: float = 0.5
    max_approach_speed: float = 1.5
    self_collision: bool = True
    weighting: bool = True

    def __post_init__(self) -> None:
        check_obstacle_parameters(self.influence_distance, self.stop_distance, self.gain, self.deceleration,
                                  self.jerk, self.capacity_share, self.max_approach_speed, self.lag_margin)


@dataclass
class PenaltyConfig:
    """The penalty parameters of method.md 3-5 (``wbc.analysis.penalties.PenaltyParameters``): k, the eq 15
    joint-limit factor's scale, enters only the extended-manipulability diagnostics; rho, alpha (1/m), beta and
    d_min (m) shape the obstacle potential of eq 19, whose gradient weights the QP's metric (the obstacle
    constraint's ``compute_metric``) and the diagnostics."""

    # The defaults are the analysis functions' own.
    k: float = PenaltyParameters.k
    rho: float = PenaltyParameters.rho
    alpha: float = PenaltyParameters.alpha
    beta: float = PenaltyParameters.beta
    d_min: float = PenaltyParameters.d_min

    def __post_init__(self) -> None:
        for name in ("k", "rho"):
            number(getattr(self, name), name, above=0)
        for name in ("alpha", "beta", "d_min"):
            number(getattr(self, name), name, at_least=0)

    def parameters(self) -> PenaltyParameters:
        """As the analysis functions take them."""
        return PenaltyParameters(k=self.k, rho=self.rho, alpha=self.alpha, beta=self.beta, d_min=self.d_min)


@dataclass
class ControllerConfig:
    """Every controller parameter, as data.

    dt: control period (s). solver: one of ``wbc.solvers.SOLVERS``. regularization: ε of ε‖Δq‖²_W.
    metric_cap: cap of each W entry. tolerance: accepted row violation of a QP solution (units of Δq).
    solve_time_limit: the longest an OSQP solve may run, s (daqp and ProxQP are bounded by iteration caps).
    velocity_scale, acceleration_scale: fractions of the robot.toml limits used by the QP bounds.
    jerk_box: add the jerk box to ``AccelerationLimit`` (off: Ruckig limits jerk; measured with the box on,
    the QP and Ruckig's zero-target-acceleration profile slow each other's braking).
    wheel_limits: add the wheel-speed rows of ``NonHolonomicBase``. relax_on_infeasible: retry an
    infeasible QP without the acceleration box, then with hold rows (``wbc.qp.RELAX_LEVELS``), before braking.
    diagnostics_every: compute the expensive diagnostics (extended manipulability, 64 SVDs per hand;
    similarity index; ~1.2 ms on the benchmark machine) every N ticks, 0 = never.
    chain: the hand chain of the manipulability diagnostics (method.md 11.1). penalty: ``PenaltyConfig``.
    max_task_rate: the fastest first-order rate (1/s) at which any task may be asked to close its error: each
    task's effective gain is capped at max_task_rate·dt (tasks with ``rate_limited`` False are exempt; inf:
    no cap). Differential IK is myopic: a gain g asks for an error decay at rate g/dt, and once the joints
    saturate at their velocity limits an acceleration-limited robot can only follow a decay rate of about
    a_max/v_max (4 s⁻¹ for humanoid15's arms) without overshoot. Measured on humanoid15 at 100 Hz (a 8 cm
    reach, perfect plant): gains 0.05 and 0.1 converge, 0.2 rings for seconds, 0.5 and 1.0 (mink's
    default) diverge into a limit cycle; hence the default 10 s⁻¹.
    """

    dt: float = 0.01
    solver: str = "daqp"
    regularization: float = 1e-3
    metric_cap: float = 1e4
    tolerance: float = 1e-6
    solve_time_limit: float = 5e-3
    velocity_scale: float = 1.0
    acceleration_scale: float = 1.0
    jerk_box: bool = False
    wheel_limits: bool = True
    relax_on_infeasible: bool = True
    diagnostics_every: int = 100
    chain: str = "hip_arm"
    max_task_rate: float = 10.0
    joint_limits: JointLimitConfig = field(default_factory=JointLimitConfig)
    obstacles: ObstacleConfig = field(default_factory=ObstacleConfig)
    penalty: PenaltyConfig = field(default_factory=PenaltyConfig)

    def __post_init__(self) -> None:
        number(self.dt, "dt", above=0)
        _check(self.solver in SOLVERS, "solver", self.solver, f"one of {list(SOLVERS)}")
        number(self.regularization, "regularization", above=0)
        number(self.metric_cap, "metric_cap", at_least=1)
        number(self.tolerance, "tolerance", above=0)
        number(self.solve_time_limit, "solve_time_limit", above=0)
        for name in ("velocity_scale", "acceleration_scale"):
            number(getattr(self, name), name, above=0, at_most=1)
        number(self.max_task_rate, "max_task_rate", above=0, finite=False)  # inf: no cap
        integer(self.diagnostics_every, "diagnostics_every", at_least=0)
        _check(self.chain in {c.value for c in Chain}, "chain", self.chain, f"one of {[c.value for c in Chain]}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "controller") -> ControllerConfig:
        """Build from a (nested) mapping; unknown or mistyped fields raise ``ConfigError`` naming them."""
        return dataclass_from_mapping(cls, data, source)

    @classmethod
    def from_toml(cls, path: str | Path) -> ControllerConfig:
        """Load a TOML file whose top level holds the fields (nested tables for joint_limits, obstacles)."""
        path = Path(path)
        return cls.from_dict(read_toml(path), str(path))


def standard_constraints(robot: RobotModel, config: ControllerConfig | None = None,
                         scene: Any = None) -> list[Constraint]:
    """The constraint set of issue 4: velocity, acceleration and joint limits, the non-holonomic base and,
    given a ``wbc.scene.Scene``, the obstacle and self-collision damper."""
    config = config or ControllerConfig()
    jl = config.joint_limits
    out: list[Constraint] = [
        VelocityLimit(robot, config.velocity_scale),
        AccelerationLimit(robot, config.acceleration_scale, jerk=config.jerk_box),
        JointLimitConstraint(robot, jl.margin, jl.braking, jl.weighting),
    ]
    if "base" in robot.group_indices:
        out.append(NonHolonomicBase(robot, config.wheel_limits))
    if scene is not None:
        ob = config.obstacles
        out.append(ObstacleConstraint(scene, ob.influence_distance, ob.stop_distance, ob.gain, ob.self_collision,
                                      ob.weighting, deceleration=ob.deceleration, jerk=ob.jerk,
                                      max_approach_speed=ob.max_approach_speed, lag_margin=ob.lag_margin,
                                      capacity_share=ob.capacity_share, penalty=config.penalty.parameters()))
    return out
