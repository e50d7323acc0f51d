"""The collision scene and its distance query (wbc/scene.py); obstacle files (wbc/obstacles.py)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wbc.errors import ConfigError
from wbc.obstacles import Obstacle, load_obstacles
from wbc.robot import RobotModel
from wbc.scene import DistanceQuery, Scene, contact_rows

TABLE = Path(__file__).resolve().parents[1] / "scenarios" / "obstacles" / "table.toml"
# The left hand's collision capsule in its body frame (humanoid15.xml).
HAND_FROM, HAND_TO, HAND_RADIUS = np.array([0.03, 0, 0]), np.array([0.225, 0, 0]), 0.035


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel()


def random_q(robot: RobotModel, rng: np.random.Generator) -> np.ndarray:
    lo, hi = robot.limits.q_min.copy(), robot.limits.q_max.copy()
    lo[:3], hi[:3] = -0.2, 0.2  # base joints are unbounded
    return rng.uniform(lo, hi)


def hand_segment_world(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    T_world_hand = robot.data.oMf[robot.model.getFrameId("left_hand", pin.FrameType.BODY)]
    return T_world_hand.act(HAND_FROM), T_world_hand.act(HAND_TO)


def segment_points(a: np.ndarray, b: np.ndarray, n: int = 20001) -> np.ndarray:
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def row_of(query, scene: Scene, pair: tuple[str, str]) -> int:
    k = scene.pairs.index(pair)
    assert k in query.active, f"pair {pair} not within the cutoff"
    return k


def test_table_file_loads():
    (table,) = load_obstacles(TABLE)
    assert table.name == "table" and table.shape == "box"
    np.testing.assert_allclose(table.size, [0.30, 0.60, 0.02])


def test_sphere_distance_is_analytic(robot):
    rng = np.random.default_rng(3)
    for _ in range(20):
        robot.update(random_q(robot, rng))
        a, b = hand_segment_world(robot)
        centre = 0.5 * (a + b) + rng.uniform(-0.15, 0.15, 3) + np.array([0.0, 0.0, 0.2])
        radius = 0.05
        scene = Scene(robot, [Obstacle("ball", "sphere", centre, np.array([radius]))], self_collision=False)
        query = scene.query(robot.q)
        expected = np.min(np.linalg.norm(segment_points(a, b) - centre, axis=1)) - radius - HAND_RADIUS
        row = row_of(query, scene, ("left_hand", "ball"))
        assert query.distance[row] == pytest.approx(expected, abs=1e-6)
        # Witness points: on the sphere and |p_a - p_b| = |d|, the normal unit and from a toward b.
        assert np.linalg.norm(query.witness_b[row] - centre) == pytest.approx(radius, abs=1e-6)
        assert np.linalg.norm(query.witness_a[row] - query.witness_b[row]) == pytest.approx(abs(expected), abs=1e-6)
        assert np.linalg.norm(query.normal[row]) == pytest.approx(1.0)
        if expected > 1e-3:
            np.testing.assert_allclose(query.witness_a[row] + expected * query.normal[row], query.witness_b[row],
                                       atol=1e-6)


def test_box_distance_is_analytic(robot):
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(40):
        robot.update(random_q(robot, rng))
        a, b = hand_segment_world(robot)
        half = rng.uniform(0.05, 0.3, 3)
        centre = 0.5 * (a + b) + rng.uniform(-0.3, 0.3, 3)
        angle = rng.uniform(-np.pi, np.pi)
        quat = np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])  # yaw about world z
        R = pin.Quaternion(quat[0], *quat[1:]).toRotationMatrix()
        # Analytic point-box distance in box axes, minimised over a dense sampling of the capsule's axis.
        local = (segment_points(a, b) - centre) @ R
        outside = np.maximum(np.abs(local) - half, 0.0)
        inside = np.minimum(np.max(np.abs(local) - half, axis=1), 0.0)
        expected = np.min(np.linalg.norm(outside, axis=1) + inside) - HAND_RADIUS
        if expected <= 1e-3 or expected > 0.29:
            continue
        scene = Scene(robot, [Obstacle("box", "box", centre, half, quat)], self_collision=False)
        query = scene.query(robot.q)
        row = row_of(query, scene, ("left_hand", "box"))
        assert query.distance[row] == pytest.approx(expected, abs=2e-6)
        checked += 1
    assert checked >= 10


# One obstacle of each shape, so that every collider pairing of the robot's geoms is exercised.
EVERY_SHAPE = [
    Obstacle("table", "box", np.array([0.7, 0.0, 0.78]), np.array([0.3, 0.6, 0.02])),
    Obstacle("ball", "sphere", np.array([0.45, 0.25, 1.05]), np.array([0.08])),
    Obstacle("post", "cylinder", np.array([0.5, -0.3, 1.0]), np.array([0.05, 0.2]),
             np.array([np.cos(0.3), np.sin(0.3), 0.0, 0.0])),
    Obstacle("bar", "capsule", np.array([0.3, 0.0, 1.3]), np.array([0.04, 0.1])),
]


def test_distance_jacobians_match_finite_differences(robot):
    scene = Scene(robot, EVERY_SHAPE)
    rng = np.random.default_rng(5)
    h = 1e-5
    checked_self = checked_obstacle = 0
    for _ in range(8):
        q = random_q(robot, rng)
        query = scene.query(q)
        fd = np.zeros_like(query.jacobian)
        for i in range(robot.nv):
            step = np.zeros(robot.nv)
            step[i] = h
            plus, minus = scene.query(q + step).distance, scene.query(q - step).distance
            k = query.active
            fd[k, i] = (plus[k] - minus[k]) / (2 * h)
        for k in query.active:
            # GJK (cylinder pairs) is accurate to ~1e-7 m, the closed-form primitives to ~1e-12.
            tol = 2e-5 if "post" in scene.pairs[k] else 1e-6
            np.testing.assert_allclose(query.jacobian[k], fd[k], atol=tol, err_msg=str(scene.pairs[k]))
            checked_self += int(k in scene.self_pairs)
            checked_obstacle += int(k in scene.obstacle_pairs)
    assert checked_self > 20 and checked_obstacle > 5


def test_penetration_gives_negative_distance_and_a_consistent_gradient(robot):
    robot.update(robot.q_home)
    a, b = hand_segment_world(robot)
    centre = 0.5 * (a + b) + np.array([0.0, 0.0, 0.08])
    scene = Scene(robot, [Obstacle("ball", "sphere", centre, np.array([0.06]))], self_collision=False)
    q = robot.q_home.copy()
    query = scene.query(q)
    row = row_of(query, scene, ("left_hand", "ball"))
    assert query.distance[row] == pytest.approx(0.08 - 0.06 - HAND_RADIUS, abs=1e-6)
    jacobian = query.jacobian[row].copy()
    i = robot.joint_names.index("left_shoulder_pitch")
    step = np.zeros(robot.nv)
    step[i] = 1e-5
    d_plus = scene.query(q + step).distance[row]
    d_minus = scene.query(q - step).distance[row]
    assert jacobian[i] == pytest.approx((d_plus - d_minus) / 2e-5, abs=1e-6)


def test_self_collision_pairs_skip_adjacent_links(robot):
    scene = Scene(robot)
    assert len(scene.obstacle_pairs) == 0
    assert ("left_forearm", "left_hand") not in scene.pairs
    assert ("left_upper_arm", "shoulder_bar") not in scene.pairs
    assert ("left_hand", "right_hand") in scene.pairs and ("left_hand", "torso") in scene.pairs
    assert ("left_upper_arm", "left_hand") in scene.pairs
    query = scene.query(robot.q_home)
    assert np.all(query.distance[query.active] > 0.03)  # nothing touches at home
    nearest = query.nearest()
    assert np.all(np.isinf(np.delete(query.distance, query.active)))
    assert scene.pairs[nearest] in {("left_upper_arm", "torso"), ("right_upper_arm", "torso")}


def test_far_pairs_are_left_out(robot):
    far = Obstacle("far", "sphere", np.array([5.0, 0.0, 1.0]), np.array([0.1]))
    scene = Scene(robot, [far], self_collision=False, cutoff=0.3)
    query = scene.query(robot.q_home)
    assert query.active.size == 0 and query.nearest() is None
    assert query.jacobian.shape == (len(scene.pairs), robot.nv) and np.all(query.distance == np.inf)


def test_queries_follow_mujoco_from_a_first_query_without_contacts(robot):
    """A query without contacts first, then the hand within the cutoff and through the ball, the forearm
    nearing: each query is the pair's own mj_geomDistance."""
    ball = Obstacle("ball", "sphere", np.array([0.62, 0.196, 1.006]), np.array([0.03]))  # 0.18 m from the hand
    scene = Scene(robot, [ball], self_collision=False, cutoff=0.15)
    assert scene.query(robot.q_home).active.size == 0
    m, d, fromto = scene.model, mujoco.MjData(scene.model), np.zeros(6)
    k = scene.pairs.index(("left_hand", "ball"))
    for x in np.linspace(0.05, 0.3, 11):
        q = robot.q_home.copy()
        q[0] = x
        query = scene.query(q)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        exact = mujoco.mj_geomDistance(m, d, int(scene._geom_a[k]), int(scene._geom_b[k]), scene.cutoff, fromto)
        assert query.distance[k] == pytest.approx(exact, abs=1e-12)
        np.testing.assert_allclose(np.hstack((query.witness_a[k], query.witness_b[k])), fromto, atol=1e-9)


# A box beside the base platform: box-box face contacts come four to a pair, at equal distances when the faces
# are parallel (base yaw 0).
STEP = Obstacle("step", "box", np.array([0.40, 0.0, 0.16]), np.array([0.1, 0.3, 0.1]))


def kept_contacts(scene: Scene) -> tuple[list[int], list[int]]:
    """The query's rule on the scene's last contacts as the bindings report them: each pair's nearest contact
    (ties: MuJoCo's first), the pairs in ascending code order if any pair reported several contacts, else in
    MuJoCo's order. Returns the codes and the contact indices."""
    contact, P = scene._collision_data.contact, len(scene.pairs)
    code_of = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(scene._geom_a, scene._geom_b, strict=True))}
    code_of |= {(b, a): P + k for (a, b), k in code_of.items()}
    runs: dict[int, list[int]] = {}
    for i, (g1, g2) in enumerate(contact.geom.tolist()):
        runs.setdefault(code_of[g1, g2], []).append(i)
    codes = sorted(runs) if any(len(run) > 1 for run in runs.values()) else list(runs)
    return codes, [min(runs[c], key=lambda i: (contact.dist[i], i)) for c in codes]


def test_a_pair_with_several_contacts_keeps_its_nearest(robot):
    """Along base moves and yaws by the step (and random arm poses among every shape), the query keeps the
    contacts of the rule in ``kept_contacts``, read off MuJoCo's own contact list."""
    scene = Scene(robot, [*EVERY_SHAPE, STEP])
    rng = np.random.default_rng(7)
    P, lengths, ties = len(scene.pairs), set(), 0  # contacts per pair, nearest contacts at a tie
    for i in range(240):
        q = random_q(robot, rng)
        q[:3] = rng.uniform(-0.05, 0.08), rng.uniform(-0.1, 0.1), 0.0 if i % 3 == 0 else rng.uniform(-0.3, 0.3)
        query = scene.query(q)
        contact = scene._collision_data.contact
        codes, kept = kept_contacts(scene)
        np.testing.assert_array_equal(query.active, np.array(codes) % P)
        np.testing.assert_array_equal(query.active_distance, contact.dist[kept])
        sign = np.where(np.array(codes) < P, 1.0, -1.0)[:, None]
        normal = contact.frame[kept, :3] * sign
        np.testing.assert_array_equal(query.active_normal, normal)
        mid, half = contact.pos[kept], normal * (0.5 * contact.dist[kept, None])  # ties differ in their points
        np.testing.assert_array_equal(query.active_points, np.hstack((mid - half, mid + half)))
        lengths.update(np.unique(contact.geom, axis=0, return_counts=True)[1].tolist())
        ties += int(any(np.count_nonzero(contact.dist == contact.dist[k]) > 1 for k in kept))
    assert {1, 2, 4} <= lengths and ties > 0  # runs of several lengths in one query: padded rows


def test_queries_built_without_init_equal_the_constructors(robot):
    """``DistanceQuery._of`` (the queries' own constructor) sets the dataclass's fields, no more, no fewer: a
    query and its copy through ``__init__`` agree in every field and every derived array."""
    scene = Scene(robot, EVERY_SHAPE)
    for q in (robot.q_home, random_q(robot, np.random.default_rng(3))):
        query = scene.query(q)
        assert query.active.size > 0
        fields = {f.name: getattr(query, f.name) for f in dataclasses.fields(DistanceQuery)}
        assert vars(query).keys() == fields.keys()
        copy = DistanceQuery(**fields)
        for name in ("distance", "witness_a", "witness_b", "normal", "jacobian"):
            np.testing.assert_array_equal(getattr(query, name), getattr(copy, name))
        assert query.nearest() == copy.nearest()
    empty = Scene(robot, [Obstacle("far", "sphere", np.array([5.0, 0.0, 1.0]), np.array([0.1]))],
                  self_collision=False).query(robot.q_home)
    assert vars(empty).keys() == fields.keys() and empty.active.size == 0


# The former query's row assembly (before contact_rows), the reference of the kernel: the contacts' [dist; pos;
# frame] by columns, each pair's nearest contact gathered through padded runs, the Jacobian as two products
# X ᵀ(L J) with X = [n; p ⊗ n] and L = blkdiag(I₃, E), E the Levi-Civita rows of p × n.
_POINT_ROWS = np.zeros((12, 6))
_POINT_ROWS[:3, :3] = np.eye(3)
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _POINT_ROWS[3 + 3 * _j + _k, 3 + _i], _POINT_ROWS[3 + 3 * _k + _j, 3 + _i] = 1.0, -1.0
_X_ROWS = np.concatenate((np.arange(4, 7), 1 + np.repeat(np.arange(3), 3)))
_N_ROWS = np.tile(np.arange(4, 7), 3)


def former_rows(scene: Scene, dist, pos, frame, geom, J):
    """(active, distance, points, normal, jacobian) of the contacts as the former ``Scene.query_current``."""
    P = len(scene.pairs)
    values = np.column_stack((dist, pos, frame)).T
    code = scene._code_of[geom[:, 0], geom[:, 1]]
    start = np.flatnonzero(np.concatenate(([True], code[1:] != code[:-1])))
    if start.size == code.size:
        C = values.copy()
    else:
        length = np.diff(start, append=code.size)
        by_code = np.argsort(code[start])
        start, length = start[by_code], length[by_code]
        width = int(length.max())
        runs = start[:, None] + np.minimum(np.arange(width), length[:, None] - 1)
        code = code[start]
        nearest = values[0].take(runs).argmin(axis=1) + width * np.arange(code.size)
        C = values.take(runs.take(nearest), axis=1)
    support = np.concatenate((scene._support, -scene._support)).take(code, axis=0)
    X = C.take(_X_ROWS, axis=0)
    X[3:] *= C.take(_N_ROWS, axis=0)
    jacobian = X.T.dot(_POINT_ROWS.dot(J)) * support
    normal = np.multiply(C[4:7].T, np.where(code < P, 1.0, -1.0)[:, None], order="C")
    half = normal * (0.5 * C[0][:, None])
    points = np.hstack((C[1:4].T - half, C[1:4].T + half))
    return np.tile(np.arange(P), 2)[code], C[0], points, normal, jacobian


def kernel_rows(kernel, scene: Scene, dist, pos, frame, geom, J):
    n = dist.size
    out = (np.full(n, -1, dtype=np.int64), np.full(n, np.nan), np.full((n, 6), np.nan), np.full((n, 3), np.nan),
           np.full((n, J.shape[1]), np.nan))
    k = kernel(dist, pos, frame, geom, scene._code_of, scene._support, J, *out)
    return tuple(o[:k] for o in out)


def assert_rows_equal(ours, former):
    """Every field equal (NaN where the former has NaN), the Jacobian within 1e-12 (its summation order)."""
    for name, a, b in zip(("active", "distance", "points", "normal"), ours[:4], former[:4], strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    np.testing.assert_allclose(ours[4], former[4], rtol=0, atol=1e-12)


@pytest.fixture(scope="module")
def shape_scene(robot) -> Scene:
    return Scene(robot, [*EVERY_SHAPE, STEP])


def test_the_query_is_the_former_query(robot, shape_scene):
    """Along random poses and base moves by the step (several contacts per pair, ties), the query's rows are
    the former assembly's on MuJoCo's own contacts: same pairs, order and values, the Jacobian within 1e-12."""
    rng = np.random.default_rng(21)
    several = 0
    for i in range(150):
        q = random_q(robot, rng)
        q[:3] = rng.uniform(-0.05, 0.08), rng.uniform(-0.1, 0.1), 0.0 if i % 3 == 0 else rng.uniform(-0.3, 0.3)
        query = shape_scene.query(q)
        contact = shape_scene._collision_data.contact
        former = former_rows(shape_scene, contact.dist, contact.pos, contact.frame, contact.geom, robot.data.J)
        assert_rows_equal((query.active, query.active_distance, query.active_points, query.active_normal,
                           query.active_jacobian), former)
        several += int(contact.dist.size > query.active.size)
    assert several > 10


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_the_contact_kernel_is_its_python_code_and_the_former_assembly(shape_scene, seed):
    """On synthetic contacts (runs of 1-4 contacts per pair in either geom order, tied, NaN, infinite and
    penetrating distances, strided like the bindings' arrays, a random J), ``contact_rows`` compiled equals its
    Python code to the last bits and the former assembly (``former_rows``)."""
    scene = shape_scene
    rng = np.random.default_rng(seed)
    P = len(scene.pairs)
    pairs = rng.choice(P, rng.integers(1, 8), replace=False)
    several = rng.random() < 0.7
    dist, geom = [], []
    for k in pairs:
        g = (scene._geom_a[k], scene._geom_b[k])[:: rng.choice([1, -1])]
        run = int(rng.integers(1, 5)) if several else 1
        geom += [g] * run
        dist += list(rng.choice([-0.01, 0.0, 0.05, 0.05, 0.2, np.nan, np.inf], run) * rng.choice([1.0, 0.999], run))
    n = len(dist)
    block = rng.normal(size=(n, 20))  # dist, pos, frame in one strided block, like mjContact
    block[:, 0] = dist
    block[:, 4:7] /= np.linalg.norm(block[:, 4:7], axis=1, keepdims=True)
    dist, pos, frame = block[:, 0], block[:, 1:4], block[:, 4:13]
    geom = np.array(geom, dtype=np.int32)
    J = np.asfortranarray(rng.normal(size=(6, scene.robot.nv)))
    ours = kernel_rows(contact_rows, scene, dist, pos, frame, geom, J)
    python = kernel_rows(contact_rows.py_func, scene, dist, pos, frame, geom, J)
    for a, b in zip(ours[:4], python[:4], strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(ours[4], python[4], rtol=0, atol=1e-14)  # LLVM may fuse multiply-adds
    assert_rows_equal(ours, former_rows(scene, dist, pos, frame, geom, J))


def test_a_contact_outside_the_declared_pairs_is_an_error(shape_scene):
    scene = shape_scene
    table = scene.model.geom("table").id
    geom = np.array([[table, table]], dtype=np.int32)
    with pytest.raises(ValueError, match="no declared pair"):
        kernel_rows(contact_rows, scene, np.zeros(1), np.zeros((1, 3)), np.eye(3).reshape(1, 9), geom,
                    np.zeros((6, scene.robot.nv)))


def test_obstacle_name_clashing_with_a_robot_geom_is_rejected(robot):
    with pytest.raises(ConfigError, match="torso"):
        Scene(robot, [Obstacle("torso", "sphere", np.zeros(3), np.array([0.1]))])


VALID = {"name": "t", "shape": "box", "pos": [0.7, 0.0, 0.78], "size": [0.3, 0.6, 0.02]}


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ({k: v for k, v in VALID.items() if k != "size"}, r"missing field obstacles\[1\]\.size"),
        ({**VALID, "shape": "cone"}, r"obstacles\[1\]\.shape = 'cone'"),
        ({**VALID, "size": [0.3, 0.6]}, r"obstacles\[1\]\.size = \[0.3, 0.6\]: expected 3"),
        ({**VALID, "size": [0.3, -0.6, 0.1]}, r"size = .*: expected sizes > 0"),
        ({**VALID, "pos": [0.7, "x", 0.78]}, r"obstacles\[1\]\.pos = "),
        ({**VALID, "quat": [1.0, 1.0, 0.0, 0.0]}, r"quat = .*unit quaternion"),
        ({**VALID, "colour": "red"}, r"obstacles\[1\]: unknown field\(s\) \['colour'\]"),
        ({**VALID, "name": "first"}, r"obstacles\[1\]\.name = 'first': expected a unique name"),
        ({**VALID, "name": 3}, r"obstacles\[1\]\.name = 3"),
        ("box", r"obstacles\[1\] = 'box': expected a table"),
    ],
)
def test_malformed_obstacle_entries_name_the_entry_and_field(tmp_path, entry, message):
    path = tmp_path / "obstacles.json"
    path.write_text(json.dumps({"obstacles": [{**VALID, "name": "first"}, entry]}))
    with pytest.raises(ConfigError, match=message):
        load_obstacles(path)


def test_malformed_obstacle_files(tmp_path):
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("[[obstacles]]\nname = \n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_obstacles(bad_toml)
    no_list = tmp_path / "none.toml"
    no_list.write_text('name = "table"\n')
    with pytest.raises(ConfigError, match=r"top level: unknown field\(s\) \['name'\]"):
        load_obstacles(no_list)
    with pytest.raises(ConfigError, match="unknown obstacle file type"):
        load_obstacles(tmp_path / "obstacles.yaml")
    with pytest.raises(ConfigError, match="cannot read"):
        load_obstacles(tmp_path / "missing.toml")
    toml = tmp_path / "ok.toml"
    toml.write_text('[[obstacles]]\nname = "ball"\nshape = "sphere"\npos = [1, 0, 1]\nsize = [0.1]\n')
    (ball,) = load_obstacles(toml)
    np.testing.assert_allclose(ball.quat, [1, 0, 0, 0])


def test_query_equals_mj_geom_distance_on_every_pair(robot):
    """The one-call mj_collision query is exact: along random walks (small steps and jumps, with penetration)
    among obstacles of every shape, the active set is the pairs whose own mj_geomDistance is below the cutoff,
    and distances, witness points and normals (oriented from geom a to geom b) are that call's."""
    scene = Scene(robot, EVERY_SHAPE)
    m, fromto = scene.model, np.zeros(6)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(11)
    q = robot.q_home.copy()
    penetrating = 0
    for step in range(300):
        scale = 0.3 if step % 50 == 0 else rng.choice([1e-3, 1e-2, 5e-2])
        q = np.clip(q + scale * rng.standard_normal(q.size), robot.limits.q_min, robot.limits.q_max)
        q[:3] = np.clip(q[:3], -0.3, 0.3)
        query = scene.query(q)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        exact, points = [], []
        for a, b in zip(scene._geom_a, scene._geom_b, strict=True):
            exact.append(mujoco.mj_geomDistance(m, d, int(a), int(b), scene.cutoff, fromto))
            points.append(fromto.copy())
        exact, points = np.array(exact), np.array(points)
        np.testing.assert_array_equal(np.sort(query.active), np.flatnonzero(exact < scene.cutoff))
        # Closed-form colliders agree to round-off. The cylinder's convex collider is iterative: its penetration
        # depth (EPA) differs by up to ~2e-4 m between the two entry points, separated distances by < 1e-9.
        k = query.active
        gjk = np.array(["post" in scene.pairs[i] for i in k], dtype=bool)
        deep = gjk & (exact[k] < 0)
        tol = np.where(deep, 5e-4, np.where(gjk, 1e-9, 1e-12))
        assert np.all(np.abs(query.active_distance - exact[k]) <= tol), (step, np.abs(query.active_distance - exact[k]))
        exact_pts = points[k]
        np.testing.assert_allclose(query.active_points[~deep], exact_pts[~deep], atol=1e-9)
        e = exact_pts[:, 3:] - exact_pts[:, :3]
        far = (np.abs(exact[k]) > 1e-6) & ~deep
        np.testing.assert_allclose(query.active_normal[far], (e / exact[k, None])[far], atol=1e-7)
        # deep cylinder contacts: the same normal direction up to EPA's accuracy
        assert np.all(np.sum(query.active_normal[deep] * (e / exact[k, None])[deep], axis=1) > 0.99)
        penetrating += int((query.active_distance < 0).sum())
    assert penetrating > 0  # the walk exercised penetrating pairs too


def test_pair_distances_equal_the_query_and_leave_the_robot_alone(robot):
    """``pair_distances`` (the stop check's exact distances ahead) equals the query pair by pair, +inf beyond
    the cutoff, and does not move the robot model."""
    scene = Scene(robot, EVERY_SHAPE)
    rng = np.random.default_rng(3)
    q = robot.q_home.copy()
    for step in range(60):
        q = np.clip(q + 0.05 * rng.standard_normal(q.size), robot.limits.q_min, robot.limits.q_max)
        q[:3] = np.clip(q[:3], -0.3, 0.3)
        query = scene.query(q)
        ahead = q + 0.02 * rng.standard_normal(q.size)
        expected = scene.query(ahead).distance
        robot.update(q)
        got = scene.pair_distances(ahead)
        np.testing.assert_array_equal(robot.q, q)
        assert np.array_equal(np.isinf(got), np.isinf(expected)), step
        finite = np.isfinite(expected)
        np.testing.assert_allclose(got[finite], expected[finite], atol=1e-12)
        assert query.active.size > 0
