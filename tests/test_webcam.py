"""The webcam lead: MediaPipe Pose on a real photo through the capture path, and the errors a user meets."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from dany.engine.errors import UserError
from dany.engine.motion.skeleton import BONES, JOINT_NAMES, heading
from dany.live import webcam
from dany.live.webcam import INSTALL_HINT, Webcam, open_capture

J = {n: k for k, n in enumerate(JOINT_NAMES)}


def _mediapipe_problem() -> str | None:
    try:
        webcam.load_pose_solution()
    except UserError as exc:
        return str(exc)
    return None


MEDIAPIPE = _mediapipe_problem()
needs_mediapipe = pytest.mark.skipif(MEDIAPIPE is not None, reason=f"mediapipe not importable: {MEDIAPIPE}")


class FakeCapture:
    """OpenCV's VideoCapture interface over one picture, N times (BGR, as cameras give them)."""

    def __init__(self, rgb: np.ndarray, n: int, fps: float = 30.0) -> None:
        self.bgr = np.ascontiguousarray(rgb[..., ::-1])
        self.left, self.fps, self.released = n, fps, False

    def read(self):
        if self.left <= 0:
            return False, None
        self.left -= 1
        return True, self.bgr.copy()

    def grab(self) -> bool:
        ok, _ = self.read()
        return ok

    def get(self, prop: int) -> float:
        return self.fps if prop == Webcam.CAP_PROP_FPS else 0.0

    def set(self, prop: int, value) -> bool:
        return False

    def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
        return True

    def release(self) -> None:
        self.released = True


@needs_mediapipe
def test_the_astronaut_photo_gives_a_plausible_standing_skeleton():
    from skimage import data

    frames = []
    capture = FakeCapture(data.astronaut(), 12)
    cam = Webcam("astronaut.png", frames.append, capture=capture, camera=False, realtime=False)
    cam.run()
    cam.close()
    assert capture.released
    assert cam.pictures == 12
    assert len(frames) == 12, "MediaPipe found no person in the astronaut photo"
    assert [f.frame for f in frames] == list(range(12))
    np.testing.assert_allclose([f.time for f in frames], np.arange(12) / 30.0)
    joints = frames[-1].joints.astype(np.float64)
    assert joints.shape == (24, 3) and np.isfinite(joints).all()
    # upright, the head over the pelvis; she faces the camera: +z, her left on +x
    assert joints[J["head"], 1] > joints[J["neck"], 1] > joints[J["spine2"], 1] > joints[J["pelvis"], 1]
    assert joints[J["pelvis"], 1] > joints[J["left_knee"], 1] > joints[J["left_ankle"], 1]
    assert joints[J["left_shoulder"], 0] > joints[J["right_shoulder"], 0]
    assert joints[J["left_hip"], 0] > joints[J["right_hip"], 0]
    assert abs(np.degrees(heading(joints[None]))[0]) < 45.0
    # feet on the floor, a person's height and bones
    assert min(joints[[7, 8, 10, 11], 1]) == pytest.approx(0.0, abs=0.02)
    assert 1.0 < joints[J["head"], 1] < 2.1  # her legs are out of the picture: MediaPipe guesses them
    width = np.linalg.norm(joints[J["left_shoulder"]] - joints[J["right_shoulder"]])
    assert 0.2 < width < 0.5
    lengths = np.array([np.linalg.norm(joints[c] - joints[p]) for c, p in BONES])
    assert lengths.min() > 0.02 and lengths.max() < 0.6
    # the same picture again and again: the dancer stands still
    pelvis = np.array([f.joints[0] for f in frames])
    assert np.ptp(pelvis, axis=0).max() < 0.05


@needs_mediapipe
def test_a_picture_without_a_person_gives_no_frame():
    frames = []
    blank = np.full((240, 320, 3), 127, np.uint8)
    cam = Webcam("blank", frames.append, capture=FakeCapture(blank, 3), camera=False, realtime=False)
    cam.run()
    cam.close()
    assert cam.pictures == 3 and frames == [] and cam.poses == 0


@needs_mediapipe
def test_a_camera_is_read_on_its_own_thread_and_the_newest_picture_used():
    from skimage import data

    frames = []
    cam = Webcam("0", frames.append, capture=FakeCapture(data.astronaut(), 20), camera=True)
    cam.start()
    cam._thread.join(20.0)
    cam.close()
    assert cam.pictures == 20
    assert 1 <= len(frames) <= 20  # pictures that came while one was detected are skipped
    assert all(b.time >= a.time for a, b in zip(frames, frames[1:], strict=False))


def test_without_mediapipe_the_error_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "mediapipe", None)
    monkeypatch.setitem(sys.modules, "mediapipe.python", None)
    monkeypatch.setitem(sys.modules, "mediapipe.python.solutions", None)
    with pytest.raises(UserError) as err:
        webcam.load_pose_solution()
    assert str(err.value).startswith(INSTALL_HINT) and "\n" not in str(err.value)


def test_a_missing_video_file_or_a_camera_that_cannot_open_is_one_line(tmp_path):
    with pytest.raises(UserError, match="no such video file"):
        open_capture(str(tmp_path / "none.mp4"))
    try:
        import cv2  # noqa: F401
    except ImportError:
        pytest.skip("OpenCV not installed")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video")
    with pytest.raises(UserError, match="cannot open the video file"):
        open_capture(str(junk))
    with pytest.raises(UserError, match="cannot open the camera 57"):
        open_capture("57")
