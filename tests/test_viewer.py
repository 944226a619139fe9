"""The viewer: pixels of rendered poses (one EGL context), exports, OSC source, window under Xvfb."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import osc_message

from dany.engine.motion.skeleton import HEAD, JOINT_NAMES
from dany.viewer.camera import Camera, Framer
from dany.viewer.scene import Clip, ViewState

ROOT = Path(__file__).resolve().parents[1]
SIZE = (160, 120)

# A standing SMPL-24 rest pose, metres, facing +z, feet on the floor.
REST = np.array(
    [
        (0, 0.95, 0), (0.08, 0.88, 0), (-0.08, 0.88, 0), (0, 1.05, 0), (0.09, 0.5, 0), (-0.09, 0.5, 0),
        (0, 1.18, 0), (0.09, 0.08, 0), (-0.09, 0.08, 0), (0, 1.25, 0), (0.1, 0.02, 0.12), (-0.1, 0.02, 0.12),
        (0, 1.45, 0), (0.07, 1.38, 0), (-0.07, 1.38, 0), (0, 1.6, 0.03), (0.18, 1.4, 0), (-0.18, 1.4, 0),
        (0.45, 1.4, 0), (-0.45, 1.4, 0), (0.7, 1.4, 0), (-0.7, 1.4, 0), (0.78, 1.4, 0), (-0.78, 1.4, 0),
    ],
    np.float32,
)  # fmt: skip


def couple(gap: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """Lead at the origin facing +z, partner `gap` metres ahead facing back."""
    partner = REST * np.float32([-1, 1, -1]) + np.float32([0, 0, gap])
    return REST.copy(), partner


def skip_or_fail(reason: str):
    """Skip where a GL piece is missing, but fail in CI, which installs them all."""
    if os.environ.get("CI"):
        pytest.fail(f"{reason} (CI must install it; see .ci/run)")
    pytest.skip(reason)


def lead_mask(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., k].astype(float) for k in range(3))
    return (r > 80) & (g > 0.3 * r) & (g < 0.75 * r) & (b < 0.3 * r)


def partner_mask(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., k].astype(float) for k in range(3))
    return (b > 80) & (r < 0.4 * b) & (g > 0.25 * b) & (g < 0.7 * b)


def green_mask(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., k].astype(float) for k in range(3))
    return (g > 120) & (r < 0.5 * g) & (b < 0.5 * g)


@pytest.fixture(scope="module")
def egl():
    """The one headless OpenGL context of these tests."""
    from dany.viewer.offscreen import egl_context

    try:
        ctx = egl_context()
    except Exception as exc:  # any failure here means no EGL driver on this machine
        skip_or_fail(f"no EGL OpenGL 3.3 context: {exc}")
    yield ctx
    ctx.release()


@pytest.fixture
def off(egl):
    """An offscreen scene without multisampling, so pixel colours are exact."""
    from dany.viewer.offscreen import Offscreen

    with Offscreen(SIZE, ctx=egl, samples=0) as o:
        o.camera.target, o.camera.yaw, o.camera.pitch, o.camera.distance = (0, 0.9, 0.4), 1.5, 0.2, 3.5
        yield o


def test_both_dancers_drawn_in_their_colours(off):
    lead, partner = couple()
    img = off.render(ViewState(lead=lead, partner=partner))
    assert lead_mask(img).sum() > 50
    assert partner_mask(img).sum() > 50
    # seen from the side, the lead (z=0) and the partner (z=0.8) occupy different columns
    lead_cols = np.nonzero(lead_mask(img).any(axis=0))[0]
    partner_cols = np.nonzero(partner_mask(img).any(axis=0))[0]
    assert abs(lead_cols.mean() - partner_cols.mean()) > 15


def test_a_troupe_is_drawn_each_partner_in_its_own_colour(off):
    lead, partner = couple()
    second = partner + np.float32([0, 0, 0.7])  # violet, behind the first (blue) as the camera sees it
    third = lead - np.float32([0, 0, 0.7])  # teal, on the lead's other side
    img = off.render(ViewState(lead=lead, partner=partner, troupe=(second, third)))
    r, g, b = (img[..., k].astype(float) for k in range(3))
    violet = (b > 120) & (r > 0.45 * b) & (r < 0.8 * b) & (g < 0.5 * b)
    teal = (g > 100) & (b > 100) & (r < 0.3 * g) & (abs(g - b) < 40)
    assert lead_mask(img).sum() > 50 and partner_mask(img).sum() > 50
    assert violet.sum() > 50 and teal.sum() > 50
    assert off.render(ViewState(lead=lead, partner=partner)).shape == img.shape


def test_joint_drawn_where_the_camera_projects_it(off):
    lead, _ = couple()
    img = off.render(ViewState(lead=lead))
    col, row = off.camera.project(lead[[HEAD]], SIZE)[0]
    patch = lead_mask(img)[int(row) - 1 : int(row) + 2, int(col) - 1 : int(col) + 2]
    assert patch.all(), "the head sphere is not where Camera.project puts it"
    # and nothing orange far from the skeleton: a corner of the image
    assert not lead_mask(img)[:, : SIZE[0] // 5].any()


def test_floor_visible_below_the_horizon_and_background_above(off):
    from dany.viewer.scene import BACKGROUND

    img = off.render(ViewState())
    col, row = off.camera.project(np.array([[0.0, 0.0, 0.4]]), SIZE)[0]
    floor_px = img[int(row), int(col)].astype(int)
    background = np.round(np.array(BACKGROUND) * 255).astype(int)
    assert np.abs(floor_px - background).max() > 15, "no floor under the dancers' spot"
    assert np.abs(img[SIZE[1] // 2 - 40, SIZE[0] - 5].astype(int) - background).max() <= 2


def test_empty_scene_draws_no_skeleton_pixels(off):
    img = off.render(ViewState(lam=0.5, frame=3, time=0.1))
    assert lead_mask(img).sum() == 0
    assert partner_mask(img).sum() == 0


def test_missing_joints_are_skipped_not_drawn_at_nan(off):
    lead, _ = couple()
    lead[HEAD] = np.nan
    img = off.render(ViewState(lead=lead))
    assert lead_mask(img).sum() > 30


def test_aligned_marker_only_on_aligned_units(off):
    lead, partner = couple()
    assert green_mask(off.render(ViewState(lead=lead, partner=partner, aligned=True))).sum() > 10
    assert green_mask(off.render(ViewState(lead=lead, partner=partner, aligned=False))).sum() == 0


def test_text_overlay_in_the_top_left(off):
    state = ViewState(lam=0.5, frame=12, num_frames=100, time=0.4, latency_ms=80.0)
    assert state.overlay_lines() == ["λ 0.50   frame 12/100   0.40 s", "latency 80 ms"]
    corner = off.render(state)[:20, :80].astype(int)
    assert (corner.min(axis=2) > 180).sum() > 20, "no light text pixels in the corner"
    off.scene.show_text = False
    assert (off.render(state)[:20, :80].min(axis=2) > 180).sum() == 0


def test_framing_keeps_a_couple_far_apart_in_view():
    lead, partner = couple(gap=3.0)
    partner = partner + np.float32([2.0, 0, 0])
    cam = Camera(yaw=0.3)
    cam.frame(np.concatenate([lead, partner]), SIZE[0] / SIZE[1])
    px = cam.project(np.concatenate([lead, partner]), SIZE)
    assert (px >= 0).all() and (px[:, 0] <= SIZE[0]).all() and (px[:, 1] <= SIZE[1]).all()


def test_framer_grows_at_once_and_eases_its_centre():
    lead, partner = couple()
    framer = Framer(smoothing_s=0.5)
    framer.update(np.concatenate([lead, partner]), 1 / 30)
    r0 = framer.radius
    far = partner + np.float32([4.0, 0, 0])
    center, radius = framer.update(np.concatenate([lead, far]), 1 / 30)
    assert radius >= 2.0 > r0
    assert 0 < center[0] < 0.5  # eased: only a step towards the new centre (2 m)


def test_png_and_gif_exports(egl, tmp_path):
    import imageio.v3 as iio

    from dany.viewer.offscreen import export, write_png

    lead, partner = couple()
    t = np.arange(12, dtype=np.float32)
    clip = Clip(
        lead=lead[None] + np.float32(0.02) * t[:, None, None],
        partner=np.repeat(partner[None], 12, 0),
        aligned=t % 2 == 0,
        fps=30.0,
    )
    write_png(tmp_path / "one.png", clip, 5, SIZE, ctx=egl)
    img = iio.imread(tmp_path / "one.png")
    assert img.shape[:2] == (SIZE[1], SIZE[0])
    assert lead_mask(img).any() and partner_mask(img).any()
    seconds = export(tmp_path / "take.gif", clip, SIZE, progress=False, ctx=egl)
    assert len(seconds) == 12
    assert iio.imread(tmp_path / "take.gif", index=None).shape[0] == 12
    clip.fps = 120.0  # too fast for GIF: every third frame at 40 fps
    assert len(export(tmp_path / "fast.gif", clip, SIZE, progress=False, ctx=egl)) == 4
    export(tmp_path / "take.mp4", clip, SIZE, progress=False, ctx=egl)
    assert (tmp_path / "take.mp4").stat().st_size > 1000


def test_gif_delays_keep_the_frame_rate_exactly():
    from dany.viewer.offscreen import gif_delays_ms

    assert gif_delays_ms(6, 30.0) == [30, 40, 30, 30, 40, 30]
    assert sum(gif_delays_ms(300, 30.0)) == 10_000


def write_take(path: Path, frames: int = 30) -> Path:
    lead, partner = couple()
    np.savez(
        path,
        lead=np.repeat(lead[None], frames, 0),
        partner=np.repeat(partner[None], frames, 0),
        aligned=np.arange(frames) % 16 < 8,
        fps=np.float32(30),
        joint_names=np.array(JOINT_NAMES),
    )
    return path


def test_cli_reports_bad_files_in_one_line(tmp_path, capsys):
    from dany.live.cli import main

    np.savez(tmp_path / "bad.npz", lead=np.zeros((5, 17, 3), np.float32), fps=30)
    assert main(["view", str(tmp_path / "bad.npz"), "--png", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "lead has shape (5, 17, 3)" in err and err.count("\n") == 1
    assert main(["view", str(tmp_path / "none.npz")]) == 2
    assert "no such file" in capsys.readouterr().err
    take = write_take(tmp_path / "take.npz")
    assert main(["view", str(take), "--png", str(tmp_path / "x.png"), "--frame", "99"]) == 2
    assert "outside the take" in capsys.readouterr().err
    assert main(["view", str(take), "--size", "big", "--png", str(tmp_path / "x.png")]) == 2
    assert "--size big" in capsys.readouterr().err


def test_cli_refuses_a_lead_without_finite_joints(tmp_path, capsys):
    from dany.live.cli import main

    path = write_take(tmp_path / "nan.npz")
    with np.load(path) as f:
        arrays = dict(f)
    arrays["lead"] = np.full_like(arrays["lead"], np.nan)
    np.savez(path, **arrays)
    assert main(["view", str(path), "--png", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nan.npz: lead has no finite joints" in err
    assert not (tmp_path / "x.png").exists()


def test_cli_views_a_bvh_file(egl, tmp_path, capsys):
    import imageio.v3 as iio

    from dany.live.cli import main

    bvh = ROOT / "tests" / "data" / "60_10_excerpt.bvh"
    out = tmp_path / "bvh.png"
    assert main(["view", str(bvh), "--png", str(out), "--size", "160x120", "--frame", "10"]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out}"
    assert lead_mask(iio.imread(out)).sum() > 20


def test_cli_max_frames_cuts_a_gif(egl, tmp_path, capsys):
    import imageio.v3 as iio

    from dany.live.cli import main

    take = write_take(tmp_path / "take.npz", frames=30)
    out = tmp_path / "short.gif"
    assert main(["view", str(take), "--gif", str(out), "--size", "160x120", "--max-frames", "5"]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out} (5 frames)"
    assert iio.imread(out, index=None).shape[0] == 5


def test_cli_contact_sheet_has_a_row_per_take_and_a_column_per_frame(egl, tmp_path, capsys):
    import imageio.v3 as iio

    from dany.live.cli import main

    real = write_take(tmp_path / "real.npz", frames=40)
    other = write_take(tmp_path / "other.npz", frames=30)
    out = tmp_path / "sheet.png"
    args = ["view", str(real), "--sheet", str(out), "--compare", str(other), "--size", "80x60"]
    assert main([*args, "--sheet-frames", "3"]) == 0
    assert capsys.readouterr().out.startswith(f"wrote {out} (240x120: 2 rows x 3 frames")
    img = iio.imread(out)
    assert img.shape == (120, 240, 3)
    for row in range(2):
        for col in range(3):
            tile = img[row * 60 : (row + 1) * 60, col * 80 : (col + 1) * 80]
            assert lead_mask(tile).sum() > 5 and partner_mask(tile).sum() > 5, (row, col)
    assert main(["view", str(real), "--compare", str(other), "--png", str(tmp_path / "x.png")]) == 2
    assert "--compare goes with --sheet" in capsys.readouterr().err


def test_file_source_plays_by_the_clock_pauses_and_steps():
    from dany.viewer.window import FileSource

    now = [0.0]
    clip = Clip(lead=np.repeat(REST[None], 100, 0), fps=50.0)
    src = FileSource(clip, clock=lambda: now[0])
    now[0] = 0.5
    assert src.latest().frame == 25
    src.toggle_pause()
    now[0] = 1.5
    assert src.latest().frame == 25 and src.latest().paused
    src.step(1)
    src.step(-3)
    assert src.latest().frame == 23
    src.toggle_pause()
    now[0] = 1.6
    assert src.latest().frame == 28
    now[0] = 2.6  # past the end: loops
    assert src.latest().frame == 78 % 100


def test_osc_source_keeps_the_latest_frames_and_reads_latency():
    from dany.viewer.osc_source import OscSource

    now = [100.0]
    src = OscSource("127.0.0.1", 0, clock=lambda: now[0])
    lead, partner = couple()

    def send(dgram: bytes) -> None:
        src.dispatcher.call_handlers_for_packet(dgram, ("127.0.0.1", 1))

    # lead time 5.0 arrives at local 100.0; the partner frame for lead time 4.9 arrives at 100.05
    send(osc_message("/lead/joints", 7, 5.0, *lead.ravel().tolist()))
    now[0] = 100.05
    send(osc_message("/partner/joints", 6, 4.9, *partner.ravel().tolist()))
    send(osc_message("/engine/status", 3, True, 12.5, 0.25, 0, "extra"))
    send(osc_message("/lead/joints", 8, 5.0))  # malformed: dropped, not drawn
    state = src.latest()
    assert state.frame == 7 and state.time == 5.0
    np.testing.assert_allclose(state.lead, lead, atol=1e-6)
    np.testing.assert_allclose(state.partner, partner, atol=1e-6)
    assert state.latency_ms == pytest.approx(150.0, abs=0.5)
    assert state.aligned and state.lam == 0.25
    assert src.dropped == 1


def test_osc_source_shows_a_troupe_sent_on_partner_i_joints():
    from dany.viewer.osc_source import OscSource

    src = OscSource("127.0.0.1", 0)
    lead, partner = couple()

    def send(dgram: bytes) -> None:
        src.dispatcher.call_handlers_for_packet(dgram, ("127.0.0.1", 1))

    send(osc_message("/partner/joints", 1, 0.1, *partner.ravel().tolist()))
    send(osc_message("/partner/2/joints", 1, 0.1, *(partner + 1).ravel().tolist()))
    send(osc_message("/partner/1/joints", 1, 0.1, *(partner + 2).ravel().tolist()))
    send(osc_message("/partner/9/joints", 1, 0.1, *partner.ravel().tolist()))  # beyond a troupe: ignored
    state = src.latest()
    np.testing.assert_allclose(state.partner, partner, atol=1e-6)
    assert len(state.troupe) == 2  # partners 1 and 2, in their order
    np.testing.assert_allclose(state.troupe[0], partner + 2, atol=1e-6)
    np.testing.assert_allclose(state.troupe[1], partner + 1, atol=1e-6)
    assert src.dropped == 0


def test_osc_source_rejects_malformed_frames_as_the_live_input_does():
    from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
    from pythonosc.osc_message import OscMessage

    from dany.viewer.osc_source import OscSource

    src = OscSource("127.0.0.1", 0)
    lead, partner = couple()
    bad = partner.copy()
    bad[3, 1] = np.nan
    far = partner + np.float32([0, 0, 30.0])  # 30 m away: garbage, as for a lead frame
    for joints in (bad, far):
        src.handle(osc_message("/partner/joints", 6, 4.9, *joints.ravel().tolist()))
    src.handle(osc_message("/partner/joints", 6, 4.9, *partner.ravel().tolist())[:-4])  # cut short
    src.handle(osc_message("/other/thing", 1.0))  # not dany's: ignored, not counted
    assert src.dropped == 3 and src.latest().partner is None
    bundle = OscBundleBuilder(IMMEDIATELY)
    bundle.add_content(OscMessage(osc_message("/lead/joints", 7, 5.0, *lead.ravel().tolist())))
    bundle.add_content(OscMessage(osc_message("/partner/joints", 6, 4.9, *partner.ravel().tolist())))
    src.handle(bundle.build().dgram)
    state = src.latest()
    assert state.frame == 7 and state.partner is not None and src.dropped == 3


def test_osc_status_with_unknown_arguments_is_ignored_gracefully():
    from dany.live.osc_in import Rejected
    from dany.viewer.osc_source import parse_view_message

    assert isinstance(parse_view_message(osc_message("/engine/status")), Rejected)
    assert isinstance(parse_view_message(osc_message("/engine/status", "x", 1.5)), Rejected)
    address, status = parse_view_message(osc_message("/engine/status", 4, 0, 3.0, 0.5, 2))
    assert address == "/engine/status"
    assert (status.index, status.aligned, status.compute_ms, status.lam, status.dropped_inputs) == (
        4,
        False,
        3.0,
        0.5,
        2,
    )
    # a newer engine that says more still shows what this viewer understands
    newer = osc_message("/engine/status", 4, 1, 3.0, 0.5, 2, "full", 120.0, 1, 35.0, "one-pass", 7, "more")
    _, newer = parse_view_message(newer)
    assert newer.aligned and newer.mode == "full"
    assert (newer.tempo_bpm, newer.forecast, newer.forecast_error_mm) == (120.0, True, 35.0)
    assert newer.guidance == "one-pass"


def test_osc_source_over_a_real_socket():
    from pythonosc.udp_client import SimpleUDPClient

    from dany.viewer.osc_source import OscSource

    src = OscSource("127.0.0.1", 0).start()
    try:
        SimpleUDPClient("127.0.0.1", src.port).send_message("/lead/joints", [1, 0.5, *REST.ravel().tolist()])
        deadline = time.monotonic() + 2.0
        while src.latest().lead is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert src.latest().frame == 1
    finally:
        src.stop()


@pytest.fixture(scope="module")
def xdisplay():
    """A private Xvfb display, or a skip when Xvfb is not installed."""
    if shutil.which("Xvfb") is None:
        skip_or_fail("Xvfb not installed (apt-get install xvfb)")
    read, write = os.pipe()
    proc = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write), "-screen", "0", "320x240x24", "-nolisten", "tcp"],
        pass_fds=(write,),
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    with os.fdopen(read) as f:
        number = f.readline().strip()
    if not number:
        proc.kill()
        skip_or_fail("Xvfb did not start")
    yield f":{number}"
    proc.terminate()
    proc.wait(timeout=5)


def test_window_opens_draws_frames_and_closes_under_xvfb(xdisplay, tmp_path):
    take = write_take(tmp_path / "take.npz")
    env = {**os.environ, "DISPLAY": xdisplay, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "dany", "view", str(take), "--size", "160x120", "--max-frames", "6"]
    done = subprocess.run([*cmd, "--stats"], env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "window: median" in done.stdout and "over 5 frames" in done.stdout


def test_keys_pause_step_and_change_lambda_only_when_live():
    import glfw

    from dany.viewer.window import FileSource, LiveSource, _Input

    class FakeScene:
        camera = Camera()

    sent = []
    clip = Clip(lead=np.repeat(REST[None], 100, 0), fps=50.0)
    files = _Input(FakeScene(), FileSource(clip, clock=lambda: 0.0), sent.append)
    files.key(None, glfw.KEY_SPACE, 0, glfw.PRESS, 0)
    files.key(None, glfw.KEY_RIGHT, 0, glfw.PRESS, 0)
    files.key(None, glfw.KEY_RIGHT_BRACKET, 0, glfw.PRESS, 0)
    assert files.source.paused and files.source.latest().frame == 1 and sent == []
    files.key(None, glfw.KEY_F, 0, glfw.PRESS, 0)
    assert not files.follow

    live = LiveSource()
    live.update(lam=0.5)
    keys = _Input(FakeScene(), live, sent.append)
    keys.key(None, glfw.KEY_RIGHT_BRACKET, 0, glfw.PRESS, 0)
    keys.key(None, glfw.KEY_RIGHT_BRACKET, 0, glfw.REPEAT, 0)
    keys.key(None, glfw.KEY_LEFT_BRACKET, 0, glfw.PRESS, 0)
    assert sent == [0.6, 0.7, 0.6]


def test_live_window_over_osc_opens_and_closes_under_xvfb(xdisplay):
    env = {**os.environ, "DISPLAY": xdisplay, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "dany", "view", "--osc", "127.0.0.1:0", "--size", "160x120"]
    done = subprocess.run([*cmd, "--max-frames", "4"], env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


def test_a_troupe_is_seen_along_the_lead_to_its_middle_not_from_the_side():
    from dany.viewer.camera import side_yaw

    lead, partner = couple(0.0)
    left, right = partner + np.float32([0.4, 0, 0.7]), partner + np.float32([-0.4, 0, 0.7])
    # one partner ahead and to the left: seen from the side of the line between them
    assert side_yaw(lead, left) == pytest.approx(np.arctan2(0.7, -0.4), abs=1e-3)
    # two spread left and right: seen along the line to their middle, so neither hides the other
    assert side_yaw(lead, left, right[None]) == pytest.approx(0.0, abs=1e-3)


def test_the_live_window_plays_a_unit_at_the_pace_of_its_own_frames():
    """`dany live --view --follow-tempo`: a unit on a clock at 1.25 (frames 1/37.5 s apart) is drawn at
    that pace, so the window keeps up with units that come every 0.21 s; at 1 at the model rate."""
    from dany.engine.runtime.unit import UnitResult
    from dany.viewer.unit_view import UnitView

    now = [0.0]
    view = UnitView(30.0, 8, clock=lambda: now[0])
    poses = np.arange(8, dtype=np.float32)[:, None, None] * np.ones((8, 24, 3), np.float32)
    for rate, expected in ((1.0, 3), (1.25, 4)):
        times = 5.0 + np.arange(8) / (30.0 * rate)
        view.show(
            UnitResult(
                index=0,
                aligned=False,
                compute_ms=1.0,
                partner=poses,
                lead=poses,
                frames=np.arange(8),
                times=times,
            )
        )
        now[0] += 0.125  # 3.75 frames at 30 fps, 4.7 at 37.5
        assert view.latest().frame == expected
