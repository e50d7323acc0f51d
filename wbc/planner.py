"""The offline plan of a hand path: a joint trajectory q(t) whose major axis follows the path's desired axis as
closely as the joints' speeds allow, with the hand on the path, within the joint limits and clearances
(docs/method.md 14).

A myopic controller cannot anticipate a turn: the arm must already be in the right region of its null space
when the desired axis turns. The plan is made in five steps:

1. **Knots.** Times along the path, at most ``knot_spacing`` apart and closer where the desired axis turns
   fast (at most ``max_axis_turn`` between knots).
2. **Candidates.** At each knot, the distinct local maxima of S with the hand on the path (``wbc.ceiling``:
   the paper's configuration search from several starts, warm-started from the neighbouring knots), and
   their continuations: from each candidate of the previous (then the next) knot, the best S within one
   step's joint reach. The reach is the velocity budget ``velocity_share``·v_max times the step, less near
   both ends, where the joints start from and come to rest (``step_budget``).
3. **A dynamic programme** picks one candidate per knot under that reach, minimising the squared gaps of S to
   the best candidate of each knot (``knot_cost``). Where the best sequence must switch branches, it can only
   do so through candidates within reach, so the switch starts early enough for the limits.
4. **Repair** of a step the programme had to take beyond reach: steps on the path within reach toward the
   sequence until it is rejoined (``repair_sequence``).
5. **Smoothing.** Each joint of the chosen sequence becomes scipy's smoothing spline with the least smoothing
   that keeps its acceleration within ``acceleration_share``·a_max (``smooth_sequence``), alternated with
   projections of the knots back onto the path; every dense sample is then moved the least onto the path
   (``project_on_path``), and q̇(t) is the clamped spline's derivative.

Why this split: the dynamic programme is global over the branches the search finds (a local optimiser over
the whole path stays on the branch it starts in, and one tried here, SLSQP over windows of knots, gained
nothing measurable at two to five times the planning time), and the smoothing makes the chosen sequence
followable within the tracker's acceleration, which a choice among discrete candidates alone is not.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline, make_smoothing_spline
from scipy.optimize import lsq_linear

from wbc.analysis.extended import conventional_and_proposed
from wbc.analysis.similarity import major_axis, similarity_index
from wbc.ceiling import Ceiling, Optimum, distinct, maximise_similarity, static_ceiling
from wbc.errors import ConfigError, InputError
from wbc.fields import integer, number, parse_json, read_text, shown
from wbc.ik import HandProblem
from wbc.paths import PathSamples
from wbc.robot import Chain, RobotModel

# Bisections of the smoothing spline's λ (``smooth_sequence``): 1.5 decades of λ per step down to ~0.01 decade.
SMOOTHING_BISECTIONS = 12
# μ of the projection's damped steps (rad⁻² against m⁻²): 1 mrad of joint motion weighs as 1 µm of hand error.
PROJECTION_DAMPING = 1e-6
# m: the largest distance of q_start's hand from the path's start for ``plan_path(from_start=True)``.
START_GAP = 1e-3
# A path sample slower than this (m/s) is at rest.
AT_REST = 1e-6
# Rounds of smoothing the knots' sequence and projecting it back onto the path before the dense plan.
SMOOTHING_ROUNDS, SMOOTHING_REFIT = 10, 2
# Knots mirrored about each end of the sequence before smoothing: the smoothing spline of data even about an
# end has zero slope there, so the plan starts and ends at rest. (Knots held at the end value instead let the
# spline cross the end at up to 0.07 rad/s, and the clamped dense plan then needed 3.5 a_max in its first tick.)
REST_KNOTS = 3
# Candidates closer than this (rad, max-norm) are one: far below a knot step's joint reach, so merging two
# never breaks a sequence within reach.
SAME_CANDIDATE = 1e-4
# Joint steps within this fraction over their budget count as within reach (the continuations end on their box).
REACH_TOLERANCE = 1e-6


@dataclass(frozen=True)
class PlannerConfig:
    """Planner parameters (module docstring).

    knot_spacing: s, the longest time between knots. max_axis_turn: rad, the largest turn of the desired axis
    between knots. min_knot_spacing: s. velocity_share, acceleration_share: the fractions of the joints'
    velocity limits the plan may use between knots and of their acceleration limits the smoothed plan may use
    (the rest is the tracker's, to correct errors).
    limit_margin: rad kept from every joint limit. clearance: m every collision pair keeps. random_starts,
    restart_every, keep: the configuration search per knot (``wbc.ceiling.static_ceiling``); tracks: the
    candidates kept per knot after the continuations (``candidate_layers``). seed: of the random
    starts.
    """

    knot_spacing: float = 0.1
    max_axis_turn: float = 0.15
    min_knot_spacing: float = 0.02
    velocity_share: float = 0.6
    acceleration_share: float = 0.3
    limit_margin: float = 0.03
    clearance: float = 0.03
    random_starts: int = 4
    restart_every: int = 10
    keep: int = 4
    tracks: int = 4
    seed: int = 0

    def __post_init__(self) -> None:
        number(self.knot_spacing, "knot_spacing", above=0)
        number(self.min_knot_spacing, "min_knot_spacing", above=0, at_most=self.knot_spacing)
        number(self.max_axis_turn, "max_axis_turn", above=0)
        for name in ("velocity_share", "acceleration_share"):
            number(getattr(self, name), name, above=0, at_most=1)
        number(self.limit_margin, "limit_margin", at_least=0)
        number(self.clearance, "clearance", at_least=0)
        integer(self.random_starts, "random_starts", at_least=0)
        for name in ("restart_every", "keep", "tracks"):
            integer(getattr(self, name), name, at_least=1)
        integer(self.seed, "seed", at_least=0)


@dataclass
class Plan:
    """A planned joint trajectory on the dense grid ``t`` (N,) s of its path.

    q, dq (N, nq): rad (m), rad/s. hand_position (N, 3): the plan's hand (forward kinematics of q), m;
    path_position (N, 3), axis (N, 3): the path it follows. s_index (N,): the plain similarity index of q
    against the axis (method.md 7); anisotropy (N,) λ₂/λ₁; manipulability_conventional and
    manipulability_proposed (N,): the translational measures of the hand's chain (method.md 2, 6).
    t_ceiling, s_ceiling (M,): the ceiling found at the knots. planning_time_s: wall time of ``plan_path``.
    """

    side: str
    joint_names: tuple[str, ...]
    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    hand_position: np.ndarray
    path_position: np.ndarray
    axis: np.ndarray
    s_index: np.ndarray
    anisotropy: np.ndarray
    manipulability_conventional: np.ndarray
    manipulability_proposed: np.ndarray
    t_ceiling: np.ndarray
    s_ceiling: np.ndarray
    planning_time_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q, dq) (nq,) at time t, linear between samples; the end values (dq = 0) after the end."""
        if t >= self.t[-1]:
            return self.q[-1].copy(), np.zeros(self.q.shape[1])
        t = max(float(t), float(self.t[0]))
        k = min(int(np.searchsorted(self.t, t, side="right")) - 1, self.t.size - 2)
        w = (t - self.t[k]) / (self.t[k + 1] - self.t[k])
        return ((1 - w) * self.q[k] + w * self.q[k + 1]), ((1 - w) * self.dq[k] + w * self.dq[k + 1])

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        out["joint_names"] = list(self.joint_names)
        return out

    def save(self, path: str | Path) -> None:
        """Write the plan as JSON (``load_plan`` reads it back)."""
        Path(path).write_text(json.dumps(self.to_json()))


_ARRAY_SHAPES = {"t": ("N",), "q": ("N", "nq"), "dq": ("N", "nq"), "hand_position": ("N", 3),
                 "path_position": ("N", 3), "axis": ("N", 3), "s_index": ("N",), "anisotropy": ("N",),
                 "manipulability_conventional": ("N",), "manipulability_proposed": ("N",),
                 "t_ceiling": ("M",), "s_ceiling": ("M",)}


def load_plan(path: str | Path) -> Plan:
    """A plan file written by ``Plan.save``; a ``ConfigError`` naming the file and the field otherwise."""
    path = Path(path)
    data = parse_json(read_text(path), str(path))
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a JSON object with the keys {sorted(_ARRAY_SHAPES)}")
    missing = [k for k in (*_ARRAY_SHAPES, "side", "joint_names") if k not in data]
    if missing:
        raise ConfigError(f"{path}: missing key(s) {missing}")
    names = data["joint_names"]
    if not (isinstance(names, list) and all(isinstance(n, str) for n in names) and names):
        raise ConfigError(f"{path}: joint_names = {names!r}: expected a list of joint names")
    sizes = {"nq": len(names)}
    arrays = {}
    for key, shape in _ARRAY_SHAPES.items():
        try:
            arr = np.asarray(data[key], dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"{path}: {key}: not an array of numbers") from None
        for axis, size in enumerate(shape):
            if isinstance(size, str) and size not in sizes and arr.ndim > axis:
                sizes[size] = arr.shape[axis]
        expected = tuple(sizes.get(s, s) if isinstance(s, str) else s for s in shape)
        if arr.shape != expected:
            raise ConfigError(f"{path}: {key}: shape {arr.shape}, expected {expected}")
        bad = np.argwhere(~np.isfinite(arr))
        if bad.size:
            raise ConfigError(f"{path}: {key}[{', '.join(map(str, bad[0]))}] = {arr[tuple(bad[0])]}: not finite")
        arrays[key] = arr
    if arrays["t"].size < 2 or np.any(np.diff(arrays["t"]) <= 0):
        raise ConfigError(f"{path}: t: expected at least 2 strictly increasing times")
    if data["side"] not in ("left", "right"):
        raise ConfigError(f"{path}: side = {data['side']!r}: expected 'left' or 'right'")
    info = data.get("info", {})
    if not isinstance(info, dict):
        raise ConfigError(f"{path}: info = {shown(info)}: expected a JSON object")
    return Plan(data["side"], tuple(names), planning_time_s=number(data.get("planning_time_s", 0.0),
                f"{path}: planning_time_s", at_least=0), info=info, **arrays)


def knot_indices(t: np.ndarray, axis: np.ndarray, config: PlannerConfig) -> np.ndarray:
    """Indices (K,) into the samples t (N,) of the knots (module docstring), first and last included."""
    out = [0]
    turned = 0.0
    for k in range(1, t.size):
        c = float(np.clip(abs(axis[k] @ axis[k - 1]), -1.0, 1.0))
        turned += math.acos(c)
        dt = t[k] - t[out[-1]]
        if dt >= config.knot_spacing - 1e-9 or (turned >= config.max_axis_turn and dt >= config.min_knot_spacing):
            out.append(k)
            turned = 0.0
    if out[-1] != t.size - 1:
        if t[-1] - t[out[-1]] < config.min_knot_spacing and len(out) > 1:
            out[-1] = t.size - 1
        else:
            out.append(t.size - 1)
    return np.asarray(out)


def knot_cost(candidates: list[Optimum]) -> np.ndarray:
    """The dynamic programme's cost of each candidate of one knot: (S_best − S)² + 0.01 (1 − S²), S_best the
    best S among them. The square of the gap to the best makes one deep dip cost more than many shallow
    ones (the plan is judged by its low percentiles); the small second term prefers high S overall."""
    S = np.array([o.S for o in candidates])
    return (S.max() - S) ** 2 + 0.01 * (1.0 - S**2) if S.size else S


def _reach_ratio(here: list[Optimum], prev: list[Optimum], budget: np.ndarray) -> np.ndarray:
    """The largest joint step between each pair of candidates as a multiple of ``budget`` (m,): (here, prev)."""
    m = budget.size
    a, b = np.array([o.x for o in here]).reshape(-1, m), np.array([o.x for o in prev]).reshape(-1, m)
    return (np.abs(a[:, None, :] - b[None, :, :]) / budget).max(axis=2, initial=0.0)


def _path_cost(candidates: list[Optimum], neighbours: list[Optimum], neighbour_cost: np.ndarray,
               budget: np.ndarray) -> np.ndarray:
    """Each candidate's path cost (1 − S² plus the cheapest neighbour within reach, +inf without one)."""
    own = knot_cost(candidates)
    if not neighbours or not candidates:
        return own
    reach = _reach_ratio(candidates, neighbours, budget) <= 1.0 + REACH_TOLERANCE
    return own + np.where(reach, neighbour_cost[None, :], np.inf).min(axis=1)


def step_budget(t: np.ndarray, speed: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
    """Each joint's reach over each step between knots at times t (K,): (K − 1, m) rad, the speed (m,) times
    the step, the speed capped near both ends by what the acceleration (m,) reaches from rest by the step's
    middle, so the sequence starts and ends at rest like the path."""
    h = np.diff(t)
    middle = 0.5 * (t[:-1] + t[1:])
    from_rest = np.minimum(middle - t[0], t[-1] - middle)[:, None]
    return np.minimum(speed[None, :], acceleration[None, :] * from_rest) * h[:, None]


def candidate_layers(problem: HandProblem, positions: np.ndarray, axes: np.ndarray, ceiling: Ceiling,
                     budget: np.ndarray, tracks: int, fixed_first: bool = False) -> list[tuple[Optimum, ...]]:
    """The candidates at each knot (K layers): the ceiling's local optima and their continuations in time, each
    continuation the best S within one step's joint reach (``budget`` (K − 1, m), ``step_budget``) of a
    candidate of the neighbouring knot, so it is reachable from its seed by construction.

    A forward sweep keeps, per knot, the ``tracks`` candidates with the best sequence from the start (a
    beam of the dynamic programme: its best continuation always survives, so a sequence within the joint
    speeds always exists); a backward sweep adds the ``tracks`` best continuations back in time from the
    later knots, which show where a later branch must already be earlier on. ``fixed_first``: the first layer
    is the ceiling's first layer alone (``plan_path(from_start=True)`` puts the start configuration there).
    """
    K = len(ceiling.optima)
    forward: list[list[Optimum]] = []
    cost = np.zeros(0)
    for k in range(K):
        problem.set_axis(axes[k])
        found = list(ceiling.optima[k])
        if k:
            found += [opt for seed in forward[-1]
                      if (opt := maximise_similarity(problem, positions[k], seed.x, budget[k - 1])) is not None]
        found = list(distinct(found, SAME_CANDIDATE))
        all_cost = _path_cost(found, forward[-1] if k else [], cost, budget[k - 1] if k else budget[0])
        best = np.argsort(all_cost, kind="stable")[:tracks]
        forward.append([found[i] for i in best])
        cost = all_cost[best]
    layers = [tuple(forward[-1])]
    cost = knot_cost(forward[-1])
    for k in range(K - 2, -1, -1):
        problem.set_axis(axes[k])
        step = budget[k]
        later = list(layers[0])
        found = distinct([opt for seed in later if (opt := maximise_similarity(
            problem, positions[k], seed.x, step)) is not None], SAME_CANDIDATE)
        found_cost = _path_cost(list(found), later, cost, step)
        best = [found[i] for i in np.argsort(found_cost, kind="stable")[:tracks]]
        layer = list(forward[k]) if k == 0 and fixed_first else list(distinct([*forward[k], *best], SAME_CANDIDATE))
        cost = _path_cost(layer, later, cost, step)
        layers.insert(0, tuple(layer))
    return layers


def choose_sequence(layers: list[tuple[Optimum, ...]], budget: np.ndarray) -> tuple[np.ndarray, int]:
    """The dynamic programme of the module docstring: one candidate per knot (K, m), minimising Σ ``knot_cost``
    with each joint's step between knots k, k+1 within budget[k] (m,); a step beyond it costs 1000 (1 + the
    largest excess ratio), so a sequence always exists. Returns the sequence and its number of over-budget
    steps."""
    K = len(layers)
    cost = [knot_cost(list(layer)) for layer in layers]
    total, back = [cost[0]], []
    for k in range(1, K):
        ratio = _reach_ratio(list(layers[k]), list(layers[k - 1]), budget[k - 1])  # (here, prev)
        # over budget: only where no candidate is within reach (a failed continuation), and then dearly
        excess = np.maximum(ratio - 1.0 - REACH_TOLERANCE, 0.0)
        step = total[-1][None, :] + np.where(excess > 0.0, 1e3 * (1.0 + excess), 0.0) + 1e-3 * ratio
        back.append(np.argmin(step, axis=1))
        total.append(cost[k] + step.min(axis=1))
    j = int(np.argmin(total[-1]))
    chosen = [j]
    for k in range(K - 2, -1, -1):
        j = int(back[k][j])
        chosen.append(j)
    chosen.reverse()
    xs = np.array([layers[k][j].x for k, j in enumerate(chosen)])
    over = np.abs(np.diff(xs, axis=0)) / budget > 1.0 + REACH_TOLERANCE
    return xs, int(over.any(axis=1).sum())


def repair_sequence(problem: HandProblem, positions: np.ndarray, axes: np.ndarray, xs: np.ndarray,
                    budget: np.ndarray) -> tuple[np.ndarray, int]:
    """The sequence xs (K, m) with every step beyond its reach (``budget`` (K − 1, m)) replaced: from the last
    knot within reach, each next knot is the configuration on the path within one step's reach nearest to the
    sequence's own (``maximise_similarity(toward=...)``), until the sequence is within reach again. Returns the
    repaired sequence and the number of steps still beyond reach (where no step on the path was found)."""
    out = xs.copy()
    left = 0
    for k in range(len(out) - 1):
        if np.all(np.abs(out[k + 1] - out[k]) <= budget[k] * (1.0 + REACH_TOLERANCE)):
            continue
        problem.set_axis(axes[k + 1])
        step = maximise_similarity(problem, positions[k + 1], out[k], budget[k], toward=xs[k + 1])
        if step is None:
            left += 1
        else:
            out[k + 1] = step.x
    return out, left


def smooth_sequence(t: np.ndarray, xs: np.ndarray, acceleration: np.ndarray, t_dense: np.ndarray,
                    lam: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The knots' sequence xs (K, m) at times t (K,) smoothed joint by joint into the acceleration limits
    (m,): scipy's smoothing spline of each joint with the least smoothing λ whose second derivative stays
    within the limit on ``t_dense`` (bisection on log λ), or with the given ``lam`` (m,) (0: interpolation).
    Returns the smoothed joints on t_dense (N, m) and the λ used (m,). The sequence is extended by the mirror
    images of its ``REST_KNOTS`` first and last knots about its ends, so the plan starts and ends at rest."""
    r = min(REST_KNOTS, t.size - 1)
    head, tail = slice(r, 0, -1), slice(-2, -2 - r, -1)
    t_ext = np.concatenate((2.0 * t[0] - t[head], t, 2.0 * t[-1] - t[tail]))
    x_ext = np.concatenate((xs[head], xs, xs[tail]))
    w = np.ones(t_ext.size)
    out, used = np.empty((t_dense.size, xs.shape[1])), np.zeros(xs.shape[1])
    for j in range(xs.shape[1]):
        if lam is not None:
            used[j] = lam[j]
            spline = (make_smoothing_spline(t_ext, x_ext[:, j], w, lam=lam[j]) if lam[j] > 0.0
                      else CubicSpline(t_ext, x_ext[:, j]))
            out[:, j] = spline(t_dense)
            continue
        spline = CubicSpline(t_ext, x_ext[:, j])
        if np.abs(spline(t_dense, 2)).max() > acceleration[j]:
            lo, hi = -12.0, 3.0  # log10 λ
            spline = make_smoothing_spline(t_ext, x_ext[:, j], w, lam=10.0**hi)
            used[j] = 10.0**hi
            for _ in range(SMOOTHING_BISECTIONS):
                mid = 0.5 * (lo + hi)
                trial = make_smoothing_spline(t_ext, x_ext[:, j], w, lam=10.0**mid)
                if np.abs(trial(t_dense, 2)).max() > acceleration[j]:
                    lo = mid
                else:
                    hi, spline, used[j] = mid, trial, 10.0**mid
        out[:, j] = spline(t_dense)
    return out, used


def project_on_path(problem: HandProblem, positions: np.ndarray, xs: np.ndarray, steps: int = 5) -> np.ndarray:
    """Each configuration xs (N, m) moved onto its hand position (N, 3) by ``steps`` Gauss–Newton steps, each
    the smallest joint step Δx within the joint limits that closes the linearised position error:
    min ‖J_v Δx − (p − p(x))‖² + μ‖Δx‖² over q_min − x ≤ Δx ≤ q_max − x (scipy's bounded-variable least
    squares, exact, μ = ``PROJECTION_DAMPING``). The least motion keeps the null-space choice, and with it S.

    The box is the robot's limits, not the search's narrower ``limit_margin`` box (``plan_path`` keeps the
    knots in that): the dense samples of a spline through the knots may graze the margin, and clipping them
    onto it sample by sample put kinks into the dense plan, joint accelerations of up to 12 a_max."""
    out = np.array(xs, dtype=float)
    m = out.shape[1]
    damping = np.sqrt(PROJECTION_DAMPING) * np.eye(m)
    limits = problem.robot.limits
    lower, upper = limits.q_min[problem.columns], limits.q_max[problem.columns]
    np.clip(out, lower, upper, out=out)
    for x, p in zip(out, positions, strict=True):
        for _ in range(steps):
            ev = problem.evaluate(x)
            residual = p - ev.position
            if np.linalg.norm(residual) < 1e-7:
                break
            step = lsq_linear(np.vstack((ev.J_v, damping)), np.concatenate((residual, np.zeros(m))),
                              bounds=(lower - x, upper - x), method="bvls")
            x += step.x
            np.clip(x, lower, upper, out=x)  # bvls may step round-off beyond a bound
    return out


def knot_ceiling(problem: HandProblem, path: PathSamples, config: PlannerConfig) -> tuple[np.ndarray, Ceiling]:
    """The knots (K,) of ``path`` and the static ceiling there (``wbc.ceiling``), with the planner's search
    settings: the configurations the plan chooses among, and its S* (also a reactive run's yardstick)."""
    knots = knot_indices(path.t, path.axis, config)
    return knots, static_ceiling(problem, path.t[knots], path.position[knots], path.axis[knots],
                                 config.random_starts, config.restart_every, config.seed, config.keep)


def plan_path(robot: RobotModel, side: str, path: PathSamples, q_start: np.ndarray, scene: Any | None = None,
              config: PlannerConfig | None = None, chain: Chain | str = Chain.HIP_ARM,
              from_start: bool = False) -> Plan:
    """Plan the hand ``side`` along ``path`` (its samples' times, positions and desired axes; module docstring).

    ``q_start`` (nq,) gives the fixed joints (base, neck, other arm) and the start the first knot is drawn to;
    ``from_start``: the plan starts at q_start itself (its hand must be at the path's start, within 1 mm; e.g.
    a phase that carries on from the last one's end, with an object in the hands), else at the first knot's
    best candidate;
    ``scene`` (``wbc.scene.Scene``) the obstacles and self-collision pairs to keep ``config.clearance``
    from. Raises ``InputError`` naming the first knot whose position no configuration reaches.
    """
    config = config or PlannerConfig()
    start = time.perf_counter()
    t, positions, axes = path.t, path.position, path.axis
    problem = HandProblem(robot, side, q_start, chain, scene, config.clearance, config.limit_margin)
    knots, ceiling = knot_ceiling(problem, path, config)
    if from_start:
        ev = problem.evaluate(problem.x(q_start))
        gap = float(np.linalg.norm(ev.position - positions[0]))
        if gap > START_GAP:
            raise InputError(f"{path.name}: from_start: the {side} hand is {gap:.4f} m from the path's start "
                             f"{positions[0].round(4).tolist()} at q_start (at most {START_GAP} m)")
        first = Optimum(problem.x(q_start), ev.S, ev.anisotropy, ev.rho)
        ceiling = replace(ceiling, optima=((first,), *ceiling.optima[1:]))
    for k, layer in zip(knots, ceiling.optima, strict=True):
        if not layer:
            raise InputError(f"path sample {k} (t = {t[k]:.3f} s, position {positions[k].tolist()}): no "
                             f"configuration puts the {side} hand there within the joint limits and clearances")
    lim = robot.limits
    speed = config.velocity_share * lim.velocity[problem.columns]
    accel = config.acceleration_share * lim.acceleration[problem.columns]
    budget = step_budget(t[knots], speed, accel)
    layers = candidate_layers(problem, positions[knots], axes[knots], ceiling, budget, config.tracks, from_start)
    xs, over_budget = choose_sequence(layers, budget)
    if over_budget:
        xs, over_budget = repair_sequence(problem, positions[knots], axes[knots], xs, budget)
    lam = None
    for k in range(SMOOTHING_ROUNDS):  # smoothing moves the hand off the path, projecting moves it back
        # λ found afresh every ``SMOOTHING_REFIT`` rounds and kept in between: the bisection is most of a round
        x_knots, lam = smooth_sequence(t[knots], xs, accel, t[knots], None if k % SMOOTHING_REFIT == 0 else lam)
        xs = project_on_path(problem, positions[knots], np.clip(x_knots, problem.lower, problem.upper))
    x_smooth, _ = smooth_sequence(t[knots], xs, accel, t)
    x_dense = project_on_path(problem, positions, x_smooth)
    # at rest at an end where the path is (``step_budget``); a path given as moving samples keeps moving
    ends = tuple("clamped" if np.linalg.norm(path.velocity[k]) < AT_REST else "not-a-knot" for k in (0, -1))
    dense = CubicSpline(t, x_dense, bc_type=ends)
    q = np.repeat(problem.q_fixed[None, :], t.size, axis=0)
    dq = np.zeros_like(q)
    q[:, problem.columns], dq[:, problem.columns] = x_dense, dense(t, 1)
    plan = measure(robot, side, t, q, dq, positions, axes, scene, chain)
    plan.t_ceiling, plan.s_ceiling = t[knots], ceiling.s_ceiling
    plan.planning_time_s = time.perf_counter() - start
    ddq = dense(t, 2)
    plan.info = {"knots": int(knots.size), "over_budget_steps": over_budget,
                 "max_velocity_ratio": float((np.abs(dq[:, problem.columns]) / lim.velocity[problem.columns]).max()),
                 "max_acceleration_ratio": float((np.abs(ddq) / lim.acceleration[problem.columns]).max())}
    if scene is not None:  # the knots keep ``clearance``; the smoothed samples between them may come closer
        plan.info["min_clearance_m"] = float(min(np.min(scene.pair_distances(qk)) for qk in q))
    return plan


def measure(robot: RobotModel, side: str, t: np.ndarray, q: np.ndarray, dq: np.ndarray, positions: np.ndarray,
            axes: np.ndarray, scene: Any | None = None, chain: Chain | str = Chain.HIP_ARM) -> Plan:
    """A ``Plan`` of the trajectory q, dq (N, nq) on t (N,) with its measures (the ceiling left empty): the
    hand position, S and anisotropy against ``axes`` (N, 3), and the conventional and proposed translational
    manipulability with the joint limits and, given a scene, the obstacle distances (method.md 2, 6)."""
    frame = robot.hand_frame(side)
    columns = robot.chain_indices(side, chain)
    lim = robot.limits
    n = t.size
    hand, s_index, aniso = np.empty((n, 3)), np.empty(n), np.empty(n)
    conventional, proposed = np.empty(n), np.empty(n)
    for k in range(n):
        robot.update(q[k])
        J = robot.jacobian(frame)[:, columns]
        hand[k] = robot.position(frame)
        axis = major_axis(J[:3], axes[k])
        s_index[k], aniso[k] = similarity_index(axes[k], axis.direction), axis.anisotropy
        d = dJ = None
        if scene is not None:
            query = scene.query_current()
            d, dJ = query.active_distance, query.active_jacobian[:, columns]
        m = conventional_and_proposed(J, q[k, columns], lim.q_min[columns], lim.q_max[columns], d, dJ)
        conventional[k] = m["conventional_translational"]["manipulability"]
        proposed[k] = m["proposed_translational"]["manipulability"]
    return Plan(side, robot.joint_names, np.asarray(t, float), q, dq, hand, np.asarray(positions, float),
                np.asarray(axes, float), s_index, aniso, conventional, proposed, np.zeros(0), np.zeros(0))
