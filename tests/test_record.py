"""Run records (``wbc.record``) round-trip through their file."""

from __future__ import annotations

import numpy as np

from wbc.record import HandRecord, RunRecord, load_record


def make_record(ticks: int = 7, nq: int = 4) -> RunRecord:
    rng = np.random.default_rng(0)
    hand = HandRecord(*(rng.normal(size=(ticks, 3)) for _ in range(3)), *(rng.random(ticks) for _ in range(4)),
                      t_ceiling=np.linspace(0, 1, 3), s_ceiling=np.array([0.9, 1.0, 0.8]))
    hand.target[2] = np.nan  # a tick without a target
    return RunRecord(t=np.arange(ticks) * 0.01, joint_names=[f"j{i}" for i in range(nq)],
                     q=rng.normal(size=(ticks, nq)), q_command=rng.normal(size=(ticks, nq)),
                     phase=np.array([0, 0, 0, 1, 1, 1, 1]), phases=["reach", "lift"], hands={"left": hand},
                     obstacle_distance=rng.random(ticks), self_distance=rng.random(ticks),
                     base_velocity=rng.normal(size=(ticks, 2)), tick_time_us=rng.random(ticks),
                     braking=np.zeros(ticks, bool), objects={"cup": rng.normal(size=(ticks, 3))},
                     object_orientation={"cup": rng.normal(size=(ticks, 4))})


def test_record_round_trips(tmp_path):
    record = make_record()
    record.save(tmp_path / "record.npz")
    back = load_record(tmp_path / "record.npz")
    assert back.joint_names == record.joint_names and back.phases == record.phases
    for name in ("t", "q", "q_command", "phase", "obstacle_distance", "self_distance", "base_velocity",
                 "tick_time_us", "braking"):
        np.testing.assert_array_equal(getattr(back, name), getattr(record, name))
    for name, value in vars(record.hands["left"]).items():
        np.testing.assert_array_equal(getattr(back.hands["left"], name), value)
    np.testing.assert_array_equal(back.objects["cup"], record.objects["cup"])
    np.testing.assert_array_equal(back.object_orientation["cup"], record.object_orientation["cup"])
    assert np.isnan(back.hands["left"].error[2]) and np.isfinite(back.hands["left"].error[3])
