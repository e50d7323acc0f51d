"""The PNG plots of a scenario run (``RunRecord``): joints, manipulability, similarity, distances, tracking,
tick time and the hands' 3-D paths with their ellipsoids (paper Figs 6, 8, 9, 12-14).

Figures are built on ``matplotlib.figure.Figure`` with an Agg canvas, so a caller's pyplot backend and state
are left alone. Every plot is written even when its data is missing (a note says so), so a run's folder always
holds the same files.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from wbc.analysis.manipulability import Ellipsoid, force_ellipsoid, velocity_ellipsoid
from wbc.record import RunRecord
from wbc.robot import Chain, RobotModel

PLOT_NAMES = ("joints.png", "manipulability.png", "similarity.png", "distances.png", "tracking.png",
              "tick_time.png", "hand_path_3d.png")
DPI = 100
MAX_POINTS = 2000  # samples per line: more only costs drawing time at this figure width
MOVE_TOL = 1e-6  # rad or m: a joint whose range is below this does not move
JOINT_GROUPS = (("base", "base_"), ("hip", "hip_"), ("neck", "neck_"), ("left arm", "left_"),
                ("right arm", "right_"))
S_ACCEPT = 0.9  # the paper's acceptance of S
N_ELLIPSOIDS = 10  # ellipsoids drawn along each hand's path
VELOCITY_SCALE = 0.08  # s: a drawn velocity semi-axis (m) is the ellipsoid's (m/s at ‖q̇‖ = 1 rad/s) times this
FORCE_SCALE = 0.02  # m/N: a drawn force semi-axis (m) per N of the force ellipsoid's (at ‖τ‖ = 1 N·m)
FORCE_CLIP = 0.15  # m: longest drawn force semi-axis (the force ellipsoid is unbounded at a singularity)
HAND_COLOURS = {"left": "C0", "right": "C1"}
VELOCITY_COLOUR, FORCE_COLOUR = "C2", "C3"


def write_plots(record: RunRecord, robot: RobotModel, out_dir: str | Path, *, title: str = "") -> list[Path]:
    """Write the run's PNGs (``PLOT_NAMES``) into ``out_dir`` (created if missing); the paths written, in order.

    ``robot`` gives joint limits and units, and the hand Jacobians at the record's q for the ellipsoids.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    builders: tuple[Callable[[RunRecord, RobotModel], Figure], ...] = (
        _joints, _manipulability, _similarity, _distances, _tracking, _tick_time, _hand_paths)
    paths = []
    for name, build in zip(PLOT_NAMES, builders, strict=True):
        fig = build(record, robot)
        fig.suptitle(f"{title}: {fig.get_suptitle()}" if title else fig.get_suptitle())
        FigureCanvasAgg(fig).print_png(out / name)
        paths.append(out / name)
    return paths


# -- helpers ---------------------------------------------------------------------------------------------------


def _new_figure(name: str, width: float, height: float, right: float = 0.25, **spacing: float) -> Figure:
    """A ``width`` × ``height`` in figure titled ``name``, ``right`` in of margin right of the axes.

    Fixed margins (in inches, so they hold at any size) draw in half the time of the constrained layout.
    ``spacing``: ``hspace`` / ``wspace`` of ``Figure.subplots_adjust``.
    """
    fig = Figure(figsize=(width, height), dpi=DPI)
    fig.subplots_adjust(left=0.85 / width, right=1.0 - right / width, bottom=0.55 / height, top=1.0 - 0.45 / height,
                        **spacing)
    fig.suptitle(name)
    return fig


def _figure(name: str, rows: int, height: float = 2.2, right: float = 0.25) -> tuple[Figure, list[Axes]]:
    """A figure of ``rows`` stacked time axes sharing t, each ``height`` in tall, suptitle ``name``."""
    fig = _new_figure(name, 9.0, 1.0 + height * rows, right, hspace=0.25 / height)
    axes = list(fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0])
    axes[-1].set_xlabel("t (s)")
    return fig, axes


def _every(ticks: int) -> slice:
    """The stride keeping a line of ``ticks`` samples within ``MAX_POINTS``."""
    return slice(None, None, max(1, -(-ticks // MAX_POINTS)))


def _marker(ticks: int) -> dict[str, str]:
    """A marker where a line of ``ticks`` samples would draw nothing (a single tick)."""
    return {"marker": "o"} if ticks == 1 else {}


def _has_data(values: np.ndarray) -> bool:
    return bool(np.isfinite(values).any())


def _note(ax: Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4")


def _phases(axes: list[Axes], record: RunRecord) -> None:
    """Vertical lines where ``record.phase`` changes on every axes, each phase's name on the first."""
    if record.t.size == 0:
        return
    starts = np.concatenate([[0], np.flatnonzero(np.diff(record.phase) != 0) + 1])
    for i in starts:
        k = int(record.phase[i])
        name = record.phases[k] if 0 <= k < len(record.phases) else f"phase {k}"
        axes[0].text(record.t[i], 0.98, f" {name}", transform=axes[0].get_xaxis_transform(), rotation=90,
                     ha="left", va="top", fontsize=8, color="0.35")
        if i > 0:
            for ax in axes:
                ax.axvline(record.t[i], color="0.6", linestyle=":", linewidth=1.0)


def _time_lines(ax: Axes, t: np.ndarray, curves: list[tuple[str, np.ndarray, dict]], quantity: str,
                thin: bool = True) -> None:
    """Plot the ``(label, values (T,), style)`` curves with a finite value against t (every ``_every`` sample
    when ``thin``); a note if none has one."""
    step = _every(t.size) if thin else slice(None)
    drawn = False
    for label, values, style in curves:
        if _has_data(values):
            ax.plot(t[step], values[step], label=label, **_marker(t.size), **style)
            drawn = True
    if not drawn:
        _note(ax, f"no {quantity} recorded")


def _legends(axes: list[Axes], loc: str = "upper right") -> None:
    """A legend on each axes that has labelled artists."""
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc=loc, fontsize=8)


# -- the time plots --------------------------------------------------------------------------------------------


def _joints(record: RunRecord, robot: RobotModel) -> Figure:
    """Angles (rad) and base positions (m) of the moving joints, one axes per group and unit; their limits."""
    q = record.q
    finite = np.isfinite(q)
    spread = (np.max(np.where(finite, q, -np.inf), axis=0, initial=-np.inf)
              - np.min(np.where(finite, q, np.inf), axis=0, initial=np.inf))
    index = robot.indices(record.joint_names)
    groups: dict[tuple[str, str], list[int]] = {}
    for j in np.flatnonzero(spread > MOVE_TOL):
        name = record.joint_names[j]
        group = next((g for g, prefix in JOINT_GROUPS if name.startswith(prefix)), "other")
        unit = "m" if robot.model.joints[int(index[j]) + 1].shortname().startswith("JointModelP") else "rad"
        groups.setdefault((group, unit), []).append(int(j))
    fig, axes = _figure("joint positions", max(1, len(groups)), right=2.1)
    if not groups:
        _note(axes[0], "no joint moves")
        axes[0].set_ylabel("q (rad)")
    step = _every(record.t.size)
    for ax, ((group, unit), joints) in zip(axes, groups.items(), strict=False):
        limited = False
        for j in joints:
            (line,) = ax.plot(record.t[step], q[step, j], label=record.joint_names[j], **_marker(record.t.size))
            for limit in (robot.limits.q_min[index[j]], robot.limits.q_max[index[j]]):
                if np.isfinite(limit):
                    ax.axhline(limit, color=line.get_color(), linestyle="--", linewidth=0.8)
                    limited = True
        if limited:
            ax.plot([], [], color="0.3", linestyle="--", linewidth=0.8, label="limit (joint's colour)")
        ax.set_ylabel(f"{group} ({unit})")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    _phases(axes, record)
    return fig


def _manipulability(record: RunRecord, robot: RobotModel) -> Figure:
    """Each hand's translational manipulability, conventional and with the penalties (proposed)."""
    fig, axes = _figure("translational manipulability", max(1, len(record.hands)))
    if not record.hands:
        _note(axes[0], "no hand recorded")
        axes[0].set_ylabel("w (m³/rad³)")
    for ax, (side, hand) in zip(axes, record.hands.items(), strict=False):
        _time_lines(ax, record.t, [("conventional", hand.manipulability_conventional, {}),
                                   ("proposed", hand.manipulability_proposed, {})], "manipulability")
        ax.set_ylabel(f"{side} w (m³/rad³)")
    _phases(axes, record)
    _legends(axes)
    return fig


def _similarity(record: RunRecord, robot: RobotModel) -> Figure:
    """S(t), its static ceiling S*(t) and λ₂/λ₁ of each hand with a desired axis; the acceptance line."""
    sides = [side for side, hand in record.hands.items() if _has_data(hand.axis)]
    fig, axes = _figure("major-axis similarity", max(1, len(sides)))
    if not sides:
        _note(axes[0], "no hand has a desired axis")
        axes[0].set_ylabel("S (1)")
    for ax, side in zip(axes, sides, strict=False):
        hand = record.hands[side]
        _time_lines(ax, record.t, [("S", hand.s_index, {}), ("λ₂/λ₁", hand.anisotropy, {"alpha": 0.7})], "S")
        if _has_data(hand.s_ceiling):
            ax.plot(hand.t_ceiling, hand.s_ceiling, drawstyle="steps-post", color="k", linewidth=1.0,
                    label="ceiling S*", **_marker(hand.t_ceiling.size))
        ax.axhline(S_ACCEPT, color="C3", linestyle="--", linewidth=0.8, label=f"S = {S_ACCEPT}")
        ax.set_ylim(-0.03, 1.03)
        ax.set_ylabel(f"{side} S, λ₂/λ₁ (1)")
    _phases(axes, record)
    _legends(axes, loc="lower right")
    return fig


def _distances(record: RunRecord, robot: RobotModel) -> Figure:
    """The smallest robot-obstacle and robot-robot distances (m)."""
    fig, axes = _figure("minimum distances", 1, height=3.0)
    _time_lines(axes[0], record.t, [("obstacle", record.obstacle_distance, {}),
                                    ("self", record.self_distance, {})], "distance")
    axes[0].set_ylabel("distance (m)")
    _phases(axes, record)
    _legends(axes)
    return fig


def _tracking(record: RunRecord, robot: RobotModel) -> Figure:
    """Each hand's distance to its target (mm)."""
    fig, axes = _figure("hand tracking error", 1, height=3.0)
    _time_lines(axes[0], record.t, [(side, hand.error * 1e3, {"color": HAND_COLOURS.get(side)})
                                    for side, hand in record.hands.items()], "tracking error")
    axes[0].set_ylabel("error (mm)")
    _phases(axes, record)
    _legends(axes)
    return fig


def _tick_time(record: RunRecord, robot: RobotModel) -> Figure:
    """The controller's compute time per tick (µs) over time and its histogram."""
    fig = _new_figure("controller tick time", 9.0, 4.0, wspace=0.3)
    over_time, histogram = fig.subplots(1, 2, width_ratios=(2, 1))
    # unthinned: a slow tick is what this plot is for, and Agg's path simplification keeps its spike
    _time_lines(over_time, record.t, [("tick", record.tick_time_us, {"linewidth": 0.8})], "tick time", thin=False)
    over_time.set_xlabel("t (s)")
    over_time.set_ylabel("tick time (µs)")
    _phases([over_time], record)
    times = record.tick_time_us[np.isfinite(record.tick_time_us)]
    if times.size:
        histogram.hist(times, bins=min(50, times.size), color="C0", label=f"{times.size} ticks")
        median = float(np.median(times))
        histogram.axvline(median, color="k", linestyle="--", linewidth=0.8, label=f"median {median:.0f} µs")
    else:
        _note(histogram, "no tick time recorded")
    histogram.set_xlabel("tick time (µs)")
    histogram.set_ylabel("ticks (count)")
    _legends([over_time, histogram])
    return fig


# -- the 3-D paths ---------------------------------------------------------------------------------------------


def _unit_sphere(n_u: int = 14, n_v: int = 8) -> np.ndarray:
    """Points of the unit sphere on a longitude-latitude grid, shape (3, n_v, n_u)."""
    u, v = np.meshgrid(np.linspace(0.0, 2.0 * np.pi, n_u), np.linspace(0.0, np.pi, n_v))
    return np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)])


def _ellipsoid_mesh(center: np.ndarray, ellipsoid: Ellipsoid, scale: float, clip: float) -> np.ndarray:
    """The drawn surface (3, n_v, n_u), m, around ``center`` (3,): semi-axes ``ellipsoid.axes`` × ``scale``,
    each at most ``clip`` m."""
    semi_axes = np.minimum(ellipsoid.axes * scale, clip)
    return center[:, None, None] + np.einsum("ij,jvu->ivu", ellipsoid.directions * semi_axes, _unit_sphere())


def _full_q(record: RunRecord, robot: RobotModel) -> np.ndarray:
    """The record's q in the robot's joint order, (T, nq); joints the record lacks stay at home."""
    q = np.tile(robot.q_home, (record.t.size, 1))
    q[:, robot.indices(record.joint_names)] = record.q
    return q


def _hand_paths(record: RunRecord, robot: RobotModel) -> Figure:
    """Each hand's measured and target path, with the velocity (left) and force (right) ellipsoids of its
    hip + arm chain at up to ``N_ELLIPSOIDS`` ticks spread along the path; equal axes, m."""
    fig = Figure(figsize=(12.0, 6.4), dpi=DPI)
    fig.subplots_adjust(left=0.0, right=0.97, bottom=0.02, top=0.93, wspace=0.08)
    fig.suptitle("hand paths and ellipsoids")
    velocity_ax = fig.add_subplot(1, 2, 1, projection="3d")
    force_ax = fig.add_subplot(1, 2, 2, projection="3d")
    kinds = ((velocity_ax, velocity_ellipsoid, VELOCITY_SCALE, np.inf, VELOCITY_COLOUR,
              f"velocity ellipsoid (× {VELOCITY_SCALE} s)"),
             (force_ax, force_ellipsoid, FORCE_SCALE, FORCE_CLIP, FORCE_COLOUR,
              f"force ellipsoid (× {FORCE_SCALE} m/N, ≤ {FORCE_CLIP} m)"))
    q = _full_q(record, robot)
    meshes: list[np.ndarray] = []
    paths: list[np.ndarray] = []
    step = _every(record.t.size)
    for side, hand in record.hands.items():
        valid = np.flatnonzero(np.isfinite(hand.position).all(axis=1) & np.isfinite(q).all(axis=1))
        picks = valid[np.unique(np.linspace(0, valid.size - 1, min(N_ELLIPSOIDS, valid.size)).round().astype(int))]
        for tick in picks:
            robot.update(q[tick])
            J_v = robot.hand_jacobian(side, Chain.HIP_ARM)[:3]
            for ax, ellipsoid, scale, clip, colour, _ in kinds:
                mesh = _ellipsoid_mesh(hand.position[tick], ellipsoid(J_v), scale, clip)
                ax.plot_wireframe(*mesh, color=colour, linewidth=0.4, alpha=0.6)
                meshes.append(mesh.reshape(3, -1).T)
        colour = HAND_COLOURS.get(side)
        n_positions = int(np.isfinite(hand.position).all(axis=1).sum())
        n_targets = int(np.isfinite(hand.target).all(axis=1).sum())
        for ax in (velocity_ax, force_ax):
            if n_positions:
                ax.plot(*hand.position[step].T, color=colour, label=f"{side} hand", **_marker(n_positions))
            if n_targets:
                ax.plot(*hand.target[step].T, color=colour, linestyle="--", linewidth=0.9, label=f"{side} target",
                        **_marker(n_targets))
        paths += [hand.position, hand.target]
    if meshes:  # a bolder legend entry than the wireframe's
        for ax, _, _, _, colour, label in kinds:
            ax.plot([], [], [], color=colour, linewidth=1.0, label=label)
    cloud = np.concatenate([*meshes, *paths, np.zeros((0, 3))])
    cloud = cloud[np.isfinite(cloud).all(axis=1)]
    for ax in (velocity_ax, force_ax):
        _equal_axes(ax, cloud)
        if not cloud.size:
            ax.text2D(0.5, 0.5, "no hand position recorded", transform=ax.transAxes, ha="center", color="0.4")
    _legends([velocity_ax, force_ax], loc="upper left")
    return fig


def _equal_axes(ax: Axes, cloud: np.ndarray, min_half: float = 0.05) -> None:
    """Labels in m and a cube around ``cloud`` (N, 3), at least ``min_half`` m in half-width, drawn as a cube."""
    if cloud.size:
        lo, hi = cloud.min(axis=0), cloud.max(axis=0)
        center, half = (lo + hi) / 2.0, max(min_half, float((hi - lo).max()) / 2.0)
    else:
        center, half = np.zeros(3), min_half
    ax.set_xlim(center[0] - half, center[0] + half)
    ax.set_ylim(center[1] - half, center[1] + half)
    ax.set_zlim(center[2] - half, center[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")

