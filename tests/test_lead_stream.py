"""LeadStream: resampling by timestamp, gap bridging, disorder, sender restarts, units."""

from __future__ import annotations

import numpy as np
import pytest

from dany.live.lead_stream import LeadStream, LeadUnit, ModelFrame, Notice, UnitAssembler
from dany.live.osc_in import LeadFrame

MODEL_FPS = 30.0
F = 8  # frames per unit, as the model's cfg.unit_frames
VELOCITY = np.linspace(-1.0, 1.0, 72).reshape(24, 3)  # m/s per coordinate


def linear_pose(t: float) -> np.ndarray:
    """A known linear motion: every coordinate moves at its own constant speed."""
    return (0.5 + VELOCITY * t).astype(np.float32)


def lead(frame: int, t: float, arrival: float | None = None, origin: float = 0.0) -> LeadFrame:
    return LeadFrame(frame, t, linear_pose(t - origin), arrival)


def frames_of(out) -> list[ModelFrame]:
    return [o for o in out if isinstance(o, ModelFrame)]


def notices_of(out) -> list[Notice]:
    return [o for o in out if isinstance(o, Notice)]


def units(items) -> list[LeadUnit]:
    """The complete units in a sequence of stream outputs, as the live session assembles them."""
    assembler = UnitAssembler(F)
    out = [assembler.add(o) for o in items if isinstance(o, ModelFrame)]
    return [u for u in out if u is not None]


def feed(stream: LeadStream, inputs) -> list:
    out = []
    for f in inputs:
        out += stream.push(f)
    return out


@pytest.mark.parametrize("in_fps", [24.0, 60.0, 120.0])
def test_resamples_by_timestamp_to_exact_interpolated_values(in_fps):
    t0 = 1000.25  # any origin on the sender's clock
    n_in = int(2 * in_fps)
    stream = LeadStream(MODEL_FPS, F)
    out = frames_of(feed(stream, [lead(i, t0 + i / in_fps, origin=t0) for i in range(n_in)]))
    last_t = t0 + (n_in - 1) / in_fps
    expected_n = int(np.floor((last_t - t0) * MODEL_FPS + 1e-6)) + 1
    assert [f.index for f in out] == list(range(expected_n))
    for k, f in enumerate(out):
        assert f.time == pytest.approx(t0 + k / MODEL_FPS, abs=1e-9)
        np.testing.assert_allclose(f.joints, linear_pose(k / MODEL_FPS), atol=2e-6)
    assert stream.stats["accepted"] == n_in and stream.dropped == 0


def test_jittered_input_still_lands_on_model_times():
    rng = np.random.default_rng(1)
    times = np.cumsum(rng.uniform(0.5, 1.5, size=200) / 90.0)
    out = frames_of(feed(LeadStream(MODEL_FPS, F), [lead(i, t) for i, t in enumerate(times)]))
    ts = np.array([f.time for f in out])
    np.testing.assert_allclose(np.diff(ts), 1 / MODEL_FPS, atol=1e-9)
    for f in out:
        np.testing.assert_allclose(f.joints, linear_pose(f.time), atol=2e-6)


def test_short_gap_is_bridged_by_interpolation():
    # 60 Hz with 0.3 s of dropped packets in the middle
    times = [i / 60 for i in range(60) if not 20 <= i < 38]
    stream = LeadStream(MODEL_FPS, F, max_gap=0.5)
    out = feed(stream, [lead(round(t * 60), t) for t in times])
    assert notices_of(out) == []
    fs = frames_of(out)
    assert [f.index for f in fs] == list(range(len(fs)))
    assert len(fs) == 30  # 0 .. 59/60 s at 30 Hz
    for f in fs:
        np.testing.assert_allclose(f.joints, linear_pose(f.time), atol=2e-6)


def test_long_gap_stops_then_resumes_with_a_new_origin_on_a_unit_boundary():
    stream = LeadStream(MODEL_FPS, F, max_gap=0.5)
    first = [lead(i, i / 60) for i in range(21)]  # 0 .. 1/3 s: model frames 0..10
    second = [lead(100 + i, 5.01 + i / 60) for i in range(10)]
    out = feed(stream, first + second)
    kinds = [(n.kind, n.index) for n in notices_of(out)]
    assert kinds == [("stopped", 11), ("resumed", 16)]
    fs = frames_of(out)
    assert [f.index for f in fs] == list(range(len(fs)))
    held = [f for f in fs if f.held]
    assert [f.index for f in held] == [11, 12, 13, 14, 15]  # the last unit completed, pose held
    np.testing.assert_array_equal(held[-1].joints, linear_pose(20 / 60))
    resumed = [f for f in fs if f.segment == 1]
    assert resumed[0].index == 16 and resumed[0].time == pytest.approx(5.01)
    assert resumed[1].time == pytest.approx(5.01 + 1 / MODEL_FPS)


def test_poll_detects_a_stopped_lead_from_the_arrival_clock():
    stream = LeadStream(MODEL_FPS, F, max_gap=0.5)
    feed(stream, [lead(i, i / 30, arrival=100 + i / 30) for i in range(5)])
    assert stream.poll(100.4) == []
    out = stream.poll(100.8)
    assert [(n.kind, n.index) for n in notices_of(out)] == [("stopped", 5)]
    assert [f.index for f in frames_of(out)] == [5, 6, 7]
    assert not stream.streaming
    out = stream.push(lead(50, 9.0, arrival=105.0))
    assert [n.kind for n in notices_of(out)] == ["resumed"]
    assert frames_of(out)[0].index == 8


def test_reordered_frames_are_put_back_in_order_and_a_duplicate_is_dropped_silently():
    order = [0, 1, 2, 4, 3, 5, 5, 6, 7, 8]
    stream = LeadStream(MODEL_FPS, F)
    out = feed(stream, [lead(i, i / 30) for i in order])
    assert [f.index for f in frames_of(out)] == [0, 1, 2, 3, 4, 5, 6, 7, 8]
    assert notices_of(out) == []
    for f in frames_of(out):  # frame 4 waited for 3: nothing was lost or interpolated across
        np.testing.assert_allclose(f.joints, linear_pose(f.time), atol=2e-6)
    stream.stop()
    assert stream.stats["duplicate"] == 1 and stream.dropped == 1
    assert stream.stats["accepted"] == 9


def test_reorder_window_waits_only_for_a_missing_frame_and_only_so_long():
    stream = LeadStream(MODEL_FPS, F, reorder_s=0.06)
    # in order: every frame is taken at once
    for i in range(4):
        assert stream.push(lead(i, i / 60, arrival=i / 60)) != [] or i % 2
    assert stream.pending == 0
    # frame 4 is lost: 5 and 6 wait for it, then go on once 5 has waited 60 ms
    assert frames_of(stream.push(lead(5, 5 / 60, arrival=5 / 60))) == []
    assert frames_of(stream.push(lead(6, 6 / 60, arrival=6 / 60))) == [] and stream.pending == 2
    assert stream.poll(5 / 60 + 0.05) == []
    out = stream.poll(5 / 60 + 0.061)
    assert [f.time for f in frames_of(out)] == pytest.approx([2 / 30, 3 / 30])
    assert stream.pending == 0 and stream.dropped == 0
    # the lost frame arriving after all is late: dropped and counted, no notice
    out = stream.push(lead(4, 4 / 60, arrival=0.2))
    assert out == [] and stream.stats["late"] == 1


def test_sender_restart_is_reported_then_followed_and_the_partner_time_goes_on():
    stream = LeadStream(MODEL_FPS, F)
    old = [lead(1000 + i, 50 + i / 30) for i in range(12)]
    new = [lead(i, i / 30) for i in range(10)]  # counter and clock reset
    out = feed(stream, old + new)
    notes = notices_of(out)
    assert [n.kind for n in notes] == ["sender_restart", "time_shift"]
    assert "1011 to 0" in notes[0].detail
    fs = frames_of(out)
    assert [f.index for f in fs] == list(range(len(fs)))
    new_seg = [f for f in fs if f.segment == 1]
    assert new_seg[0].index == 16  # old unit completed by holding, new sender from a unit boundary
    assert len(new_seg) == 10  # no frame lost
    # the partner's time never goes back: the new clock is shifted to go on after the held frames
    times = np.array([f.time for f in fs])
    assert (np.diff(times) > 0).all()
    np.testing.assert_allclose(times[16:], 50 + np.arange(16, 26) / 30)
    for f in new_seg:  # the poses are the new sender's, at its own instants
        np.testing.assert_allclose(f.joints, linear_pose(f.time - times[16]), atol=2e-6)
    assert stream.dropped == 0


def test_two_interleaved_senders_are_reported_not_mixed():
    stream = LeadStream(MODEL_FPS, F)
    inputs = []
    for i in range(40):
        inputs.append(lead(500 + i, 10 + i / 30))  # sender A
        other = LeadFrame(20 + i, 3 + i / 30, np.full((24, 3), 9.0, np.float32))  # sender B
        inputs.append(other)
    out = feed(stream, inputs)
    notes = notices_of(out)
    assert [n.kind for n in notes] == ["second_sender"]
    fs = frames_of(out)
    assert len(fs) == 40 and all(f.segment == 0 for f in fs)
    assert not any((f.joints == 9.0).any() for f in fs)  # B never leaks into the stream
    assert stream.dropped + stream.pending == 40


def test_clock_jump_without_a_pause_is_not_a_stop():
    stream = LeadStream(MODEL_FPS, F)
    inputs = [lead(i, i / 30, arrival=i / 30) for i in range(10)]
    inputs += [lead(10 + i, 7000 + i / 30, arrival=(10 + i) / 30) for i in range(6)]
    out = feed(stream, inputs)
    assert [n.kind for n in notices_of(out)] == ["sender_restart"]


def test_units_group_eight_frames_complete_after_the_eighth():
    stream = LeadStream(MODEL_FPS, F)
    out = feed(stream, [lead(i, i / 30) for i in range(20)])
    us = list(units(out))
    assert [u.index for u in us] == [0, 1]  # frames 16..19 are an incomplete unit
    assert us[1].frames.tolist() == list(range(8, 16))
    assert us[1].joints.shape == (8, 24, 3) and us[1].joints.dtype == np.float32
    np.testing.assert_allclose(us[1].times, np.arange(8, 16) / 30)
    # an assembler that joins mid-unit waits for the next unit boundary
    assert [u.index for u in units(frames_of(out)[3:19])] == [1]


def test_units_across_a_stop():
    stream = LeadStream(MODEL_FPS, F)
    out = feed(stream, [lead(i, i / 30) for i in range(20)])
    out += stream.stop()
    us = list(units(out))
    assert [u.index for u in us] == [0, 1, 2]
    assert us[2].held.tolist() == [False] * 4 + [True] * 4


def test_constructor_validates():
    with pytest.raises(ValueError):
        LeadStream(0, F)
    with pytest.raises(ValueError):
        LeadStream(30, F, max_gap=0)


def test_a_looped_take_jumps_in_place_without_shifting_the_partner_time():
    """`dany replay --loop`: counter and clock go on, the body jumps back to the take's start."""
    stream = LeadStream(MODEL_FPS, F)
    inputs = []
    for wrap in range(5):  # a 1 s take at 60 Hz, looped: the body walks 1.5 m, then jumps back
        for i in range(60):
            k = 60 * wrap + i
            walked = np.float32(1.5 * i / 59)
            inputs.append(LeadFrame(k, k / 60, linear_pose(k / 60) + walked, k / 60))
    out = feed(stream, inputs)
    assert [n.kind for n in notices_of(out)] == ["lead_jump"] * 4
    fs = frames_of(out)
    times = np.array([f.time for f in fs])
    # one segment, every model frame on the lead's own grid: no held padding, no time shift
    assert {f.segment for f in fs} == {0} and not any(f.held for f in fs)
    np.testing.assert_allclose(times, np.arange(len(fs)) / MODEL_FPS, atol=1e-9)
    assert len(fs) == 150  # 5 s at 30 fps: no frame lost to the jumps


def test_on_a_pace_each_unit_is_timed_at_its_rate_as_the_offline_model_clock():
    """`dany live --follow-tempo`: where a unit ends the pace gives the next unit's rate; its frames
    follow 1 / (rate * fps) apart, interpolated from the lead, at the times offline generation puts
    its model frames (tempo.model_clock) for the same beats heard."""
    from dany.engine.runtime import tempo

    beats = np.concatenate([np.arange(5.0, 300.0, 16.0), 293.0 + 12.8 * np.arange(1, 40)])  # 1.25x at 300
    follower, heard = tempo.TempoFollower(), [0]

    def pace(t: float) -> float:  # the offline rule: the beats by the room frame where the unit ended
        upto = int(np.searchsorted(beats, t * MODEL_FPS + 1e-9, side="right"))
        follower.hear(beats[heard[0] : upto])
        heard[0] = upto
        return follower.next_rate(t * MODEL_FPS, MODEL_FPS, F)

    stream = LeadStream(MODEL_FPS, F, pace=pace)
    out = frames_of(feed(stream, [lead(i, i / 60.0) for i in range(60 * 22)]))  # a 60 Hz rig, 22 s
    expected = tempo.model_clock(22 * 30, beats, MODEL_FPS, F) / MODEL_FPS
    times = np.array([f.time for f in out])
    n = min(len(times), len(expected))
    assert n > 700 and times[:n] == pytest.approx(expected[:n], abs=1e-9)
    for f in out[::37]:
        np.testing.assert_allclose(f.joints, linear_pose(f.time), atol=2e-6)
    steps = np.diff(times)
    assert steps[times[:-1] < 9.0] == pytest.approx(1 / MODEL_FPS)  # the clock is the room's before
    assert 1 / (MODEL_FPS * steps[-1]) == pytest.approx(1.25, abs=1e-3)
    made = units(out)
    assert made[-1].step_after == pytest.approx(1 / (1.25 * MODEL_FPS), abs=1e-5)
