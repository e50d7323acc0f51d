"""The static ceiling S*(t) of the similarity index along a hand path (method.md 7).

At each sample, S* = max over the chain's joints x of S(x) = |θ̂ᵀv₁(x)| subject to the hand on the path
(p(x) = p(t), three equalities), the joint limits (a box) and every pair of the scene at least d_min apart
(inequalities), the other joints fixed. S = √(1 − e) with e the alignment error of method.md 8, so the
search minimises e with its analytic gradient (``wbc.ik.HandProblem``) by SLSQP from several starts: the
previous sample's optimum (the ceiling is continuous where the optimum is), the previous sample's other
local optima, and random configurations of the chain first put on the path by ``wbc.ik.solve_ik``. Every
local optimum found is kept: they are the planner's candidates (``wbc.planner``).

S* is a yardstick, not a plan: each sample is optimised alone, so consecutive optima may lie far apart in
joint space, faster than the joints can move.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from wbc.ik import HandProblem, solve_ik

# A local optimum must put the hand within this of the path (m) and keep the clearance to count.
ON_PATH = 1e-4
# Two optima closer than this in joint space (rad, max-norm) are one.
SAME_OPTIMUM = 0.05


@dataclass(frozen=True)
class Optimum:
    """A local optimum of one sample: ``x`` (m,) chain joints, ``S``, ``anisotropy`` λ₂/λ₁, ``rho``."""

    x: np.ndarray
    S: float
    anisotropy: float
    rho: float


@dataclass(frozen=True)
class Ceiling:
    """S*(t) on the samples ``t`` (N,): ``s_ceiling`` (N,), ``q`` (N, nq) the best configuration of each
    sample, ``anisotropy`` (N,) of it, ``optima`` the kept local optima per sample (best first)."""

    t: np.ndarray
    s_ceiling: np.ndarray
    q: np.ndarray
    anisotropy: np.ndarray
    optima: tuple[tuple[Optimum, ...], ...]


def maximise_similarity(problem: HandProblem, p_target: np.ndarray, x0: np.ndarray,
                        step: np.ndarray | None = None, max_iterations: int = 60,
                        toward: np.ndarray | None = None) -> Optimum | None:
    """The local maximum of S from x0 (m,) with the hand at ``p_target`` (3,) (module docstring), or None
    when SLSQP ends off the path or inside the clearance. ``step`` (m,): search only within x0 ± step (the
    joints' reach over a time step, for the planner's continuations). ``toward`` (m,): instead of S, the
    configuration nearest to it under the same constraints (min ‖x − toward‖², the planner's repair)."""

    def value(x: np.ndarray) -> float:
        if toward is None:
            return problem.evaluate(x).e
        d = x - toward
        return float(d @ d)

    def gradient(x: np.ndarray) -> np.ndarray:
        return problem.evaluate(x).de if toward is None else 2.0 * (x - toward)

    constraints = [{"type": "eq", "fun": lambda x: problem.evaluate(x).position - p_target,
                    "jac": lambda x: problem.evaluate(x).J_v}]
    if problem.scene is not None:
        constraints.append({"type": "ineq", "fun": lambda x: problem.evaluate(x).clearance,
                            "jac": lambda x: problem.evaluate(x).dclearance})
    lower, upper = problem.lower, problem.upper
    if step is not None:
        lower, upper = np.maximum(lower, x0 - step), np.minimum(upper, x0 + step)
    bounds = list(zip(lower, upper, strict=True))
    x0 = np.clip(x0, lower, upper)
    result = minimize(value, x0, jac=gradient, bounds=bounds, constraints=constraints, method="SLSQP",
                      options={"maxiter": max_iterations, "ftol": 1e-9})
    x = np.clip(result.x, lower, upper)
    ev = problem.evaluate(x)
    if np.linalg.norm(ev.position - p_target) > ON_PATH or (ev.clearance.size and ev.clearance.min() < -1e-4):
        return None
    return Optimum(x, ev.S, ev.anisotropy, ev.rho)


def distinct(optima: list[Optimum], tolerance: float = SAME_OPTIMUM) -> tuple[Optimum, ...]:
    """The optima best first, one per cluster of ``tolerance`` (rad, max-norm)."""
    kept: list[Optimum] = []
    for opt in sorted(optima, key=lambda o: -o.S):
        if all(np.abs(opt.x - k.x).max() > tolerance for k in kept):
            kept.append(opt)
    return tuple(kept)


def sample_optima(problem: HandProblem, p_target: np.ndarray, axis: np.ndarray, seeds: list[np.ndarray],
                  random_starts: int, rng: np.random.Generator, keep: int = 4) -> tuple[Optimum, ...]:
    """The distinct local optima of S at one sample (best first, at most ``keep``), from the chain seeds (each
    already near the path) and ``random_starts`` random configurations put on the path by IK first."""
    problem.set_axis(None)  # the IK of the random starts needs no alignment quantities
    starts = list(seeds)
    for _ in range(random_starts):
        ik = solve_ik(problem, p_target, rng.uniform(problem.lower, problem.upper), max_evaluations=60)
        if ik.error < 1e-2:
            starts.append(problem.x(ik.q))
    problem.set_axis(axis)
    found = [opt for x0 in starts if (opt := maximise_similarity(problem, p_target, x0)) is not None]
    return distinct(found)[:keep]


def static_ceiling(problem: HandProblem, t: np.ndarray, positions: np.ndarray, axes: np.ndarray,
                   random_starts: int = 6, restart_every: int = 5, seed: int = 0, keep: int = 4) -> Ceiling:
    """S*(t) over samples t (N,), hand positions (N, 3) and desired axes (N, 3) (module docstring).

    A forward sweep starts each sample from the previous sample's kept optima, and every ``restart_every``-th
    sample also from ``random_starts`` random configurations (seeded by ``seed``; the first sample from the
    problem's fixed configuration too); a backward sweep then starts each sample from the next one's optima,
    so a branch found late reaches back to where it began. A sample where no start reaches the path gets
    S* = 0 and its neighbour's configuration.
    """
    rng = np.random.default_rng(seed)
    n = len(positions)
    optima: list[tuple[Optimum, ...]] = [()] * n
    previous: tuple[Optimum, ...] = ()
    for k in range(n):
        seeds = [o.x for o in previous] or [problem.x(problem.q_fixed)]
        restarts = random_starts if k % restart_every == 0 or not previous else 0
        optima[k] = sample_optima(problem, positions[k], axes[k], seeds, restarts, rng, keep)
        previous = optima[k] or previous
    for k in range(n - 2, -1, -1):
        known = [o.x for o in optima[k]]
        seeds = [o.x for o in optima[k + 1] if all(np.abs(o.x - x).max() > SAME_OPTIMUM for x in known)]
        if seeds:
            found = sample_optima(problem, positions[k], axes[k], seeds, 0, rng, keep)
            optima[k] = distinct([*optima[k], *found])[:keep]
    s_ceiling, qs, anisotropy = np.zeros(n), np.zeros((n, problem.q_fixed.size)), np.ones(n)
    last = problem.x(problem.q_fixed)
    for k, found in enumerate(optima):
        if found:
            last = found[0].x
            s_ceiling[k], anisotropy[k] = found[0].S, found[0].anisotropy
        qs[k] = problem.q(last)
    return Ceiling(np.asarray(t, dtype=float), s_ceiling, qs, anisotropy, tuple(optima))
