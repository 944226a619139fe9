"""`dany live --webcam [INDEX|VIDEO]`: the lead from a camera or a video file, by MediaPipe Pose.

Each picture goes through MediaPipe Pose (the `mediapipe.solutions.pose` API with its
bundled full model, `model_complexity=1`); its 33 world landmarks become SMPL-24 joints
in dany's frame (`engine.motion.landmarks.smpl_from_mediapipe`), and `RootTracker` puts
the pelvis on the floor from where the hips are in the picture and how large the body
appears (a still camera with a horizontal field of view of `fov_deg`, 60 degrees unless
told), the lowest foot on y = 0. Each pose is a `LeadFrame` (frame counter, capture time
in seconds since the webcam started) into the same stream as `/lead/joints`: `LocalFeed`
hands them to the OSC receiver's thread through a loopback socket, so the sender lock,
the reorder window, the plausibility checks and the resampling are the same. A picture
without a person gives no frame (a long gap ends the lead's segment, as a silent rig does).

A camera (an OpenCV VideoCapture index) is read on its own thread, which keeps only the
newest picture, so a pose is never computed on a stale one; a video file is played at
its frame rate (pictures the detector cannot keep up with are skipped), stamped with its
own time. cv2 and mediapipe are imported only here and only when a webcam is opened.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dany.engine.errors import UserError
from dany.engine.motion.landmarks import RootTracker, camera_position, focal_length, smpl_from_mediapipe
from dany.live.addresses import LEAD_ADDRESS
from dany.live.osc_in import LeadFrame

log = logging.getLogger("dany.live")

INSTALL_HINT = "--webcam needs mediapipe: pip install 'dany[webcam]'"
DEFAULT_FOV_DEG = 60.0
WEBCAM_SOURCE = ("webcam", 0)  # the source address its frames carry


def load_cv2():
    """OpenCV, or a one-line UserError saying how to install it."""
    try:
        import cv2
    except ImportError as exc:
        raise UserError(f"{INSTALL_HINT} ({exc})") from None
    return cv2


def load_pose_solution():
    """`mediapipe.solutions.pose`, or a one-line UserError saying how to install it."""
    try:
        from mediapipe.python.solutions import pose
    except ImportError as exc:
        raise UserError(f"{INSTALL_HINT} ({exc})") from None
    except Exception as exc:  # a broken install (a protobuf or numpy it does not take)
        raise UserError(
            f"{INSTALL_HINT}: it is installed but does not load ({type(exc).__name__}: {exc})"
        ) from None
    return pose


class PoseDetector:
    """MediaPipe Pose on RGB pictures: (world (33, 3), image (33, 2) in pixels, visibility (33,)) or None."""

    def __init__(self, model_complexity: int = 1, min_confidence: float = 0.5) -> None:
        pose = load_pose_solution()
        self._pose = pose.Pose(
            static_image_mode=False,
            model_complexity=model_complexity,  # 1, the full model, ships in the wheel (0 and 2 are downloaded)
            smooth_landmarks=True,
            enable_segmentation=False,
            min_detection_confidence=min_confidence,
            min_tracking_confidence=min_confidence,
        )

    def __call__(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        result = self._pose.process(rgb)
        if result.pose_world_landmarks is None or result.pose_landmarks is None:
            return None
        h, w = rgb.shape[:2]
        world = np.array([(p.x, p.y, p.z) for p in result.pose_world_landmarks.landmark], dtype=np.float64)
        image = np.array([(p.x * w, p.y * h) for p in result.pose_landmarks.landmark], dtype=np.float64)
        vis = np.array([p.visibility for p in result.pose_landmarks.landmark], dtype=np.float64)
        return world, image, vis

    def close(self) -> None:
        self._pose.close()


def parse_source(spec: str) -> int | Path:
    """'0', '1'...: a camera index; anything else a video file's path."""
    text = str(spec).strip()
    return int(text) if text.isdigit() else Path(text)


def open_capture(spec: str):
    """An OpenCV VideoCapture on a camera index or a video file; UserError when it cannot be opened."""
    source = parse_source(spec)
    if isinstance(source, Path) and not source.exists():
        raise UserError(f"--webcam {spec}: no such video file (give a camera index such as 0, or a video)")
    cv2 = load_cv2()
    capture = cv2.VideoCapture(source if isinstance(source, int) else str(source))
    if not capture.isOpened():
        capture.release()
        what = f"camera {source}" if isinstance(source, int) else f"video file {source}"
        raise UserError(f"--webcam {spec}: cannot open the {what}")
    return capture


class Webcam:
    """Pictures -> poses -> LeadFrames given to `emit`, on its own thread (`start`) or in `run()`.

    capture: an object with OpenCV's VideoCapture interface (read, get, release); by
    default opened from spec. detector: a PoseDetector (default: MediaPipe's). With
    `camera` (default: spec is an index) the newest picture is always the one used; else
    the pictures are played at the capture's frame rate (`realtime`) or as fast as they
    are detected (realtime=False: tests, offline).
    """

    CAP_PROP_FPS = 5  # cv2.CAP_PROP_FPS
    CAP_PROP_BUFFERSIZE = 38  # cv2.CAP_PROP_BUFFERSIZE

    def __init__(
        self,
        spec: str = "0",
        emit: Callable[[LeadFrame], None] | None = None,
        *,
        capture=None,
        detector=None,
        camera: bool | None = None,
        realtime: bool = True,
        fov_deg: float = DEFAULT_FOV_DEG,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.spec = str(spec)
        self.camera = isinstance(parse_source(spec), int) if camera is None else camera
        self.emit = emit if emit is not None else (lambda frame: None)
        self.detector = detector if detector is not None else PoseDetector()
        try:
            self.capture = capture if capture is not None else open_capture(self.spec)
        except BaseException:
            if detector is None:
                self.detector.close()
            raise
        fps = float(self.capture.get(self.CAP_PROP_FPS) or 0.0)
        self.fps = fps if 1.0 <= fps <= 240.0 else 30.0
        if self.camera:
            with contextlib.suppress(Exception):  # not every backend has it
                self.capture.set(self.CAP_PROP_BUFFERSIZE, 1)
        self.realtime = realtime
        self.fov_deg = fov_deg
        self.clock = clock
        self.tracker = RootTracker()
        self.pictures = 0  # pictures read
        self.poses = 0  # pictures with a person: frames emitted
        self._t0: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._reader: threading.Thread | None = None
        self._latest: tuple[np.ndarray, float] | None = None
        self._cond = threading.Condition()
        self._ended = False
        self.last: LeadFrame | None = None

    # ---- one picture -------------------------------------------------------------------------
    def process(self, bgr: np.ndarray, t: float) -> LeadFrame | None:
        """The pose in one BGR picture taken at time t (seconds) as a placed LeadFrame, or None."""
        rgb = np.ascontiguousarray(bgr[..., ::-1])
        found = self.detector(rgb)
        if found is None:
            return None
        world, image, vis = found
        joints = smpl_from_mediapipe(world)
        h, w = rgb.shape[:2]
        cam = camera_position(image, world, focal_length(w, self.fov_deg), (w / 2.0, h / 2.0), vis)
        placed = self.tracker.place(joints, cam, t)
        if not np.isfinite(placed).all():
            return None
        frame = LeadFrame(self.poses, float(t), placed.astype(np.float32), None, WEBCAM_SOURCE)
        self.poses += 1
        self.last = frame
        self.emit(frame)
        return frame

    # ---- the loops ---------------------------------------------------------------------------
    def _read_camera(self) -> None:
        while not self._stop.is_set():
            ok, picture = self.capture.read()
            now = self.clock()
            with self._cond:
                if not ok or picture is None:
                    self._ended = True
                    self._cond.notify_all()
                    return
                self.pictures += 1
                self._latest = (picture, now)
                self._cond.notify_all()

    def run(self) -> None:
        """Detect until the capture ends or `close()`; the thread's work, or a call of its own."""
        try:
            if self.camera:
                self._run_camera()
            else:
                self._run_file()
        except Exception:
            log.exception("webcam stopped")

    def _run_camera(self) -> None:
        self._reader = threading.Thread(target=self._read_camera, name="webcam-read", daemon=True)
        self._reader.start()
        while not self._stop.is_set():
            with self._cond:
                self._cond.wait_for(
                    lambda: self._latest is not None or self._ended or self._stop.is_set(), 0.5
                )
                item, self._latest = self._latest, None
                if item is None and self._ended:
                    return
            if item is None:
                continue
            picture, taken = item
            if self._t0 is None:
                self._t0 = taken
            self.process(picture, taken - self._t0)

    def _run_file(self) -> None:
        period = 1.0 / self.fps
        start = self.clock()
        k = 0
        while not self._stop.is_set():
            if self.realtime:  # skip the pictures whose time has passed, wait for the next one's
                due = int((self.clock() - start) / period)
                while k < due:
                    if not self.capture.grab():
                        return
                    self.pictures += 1
                    k += 1
                delay = start + k * period - self.clock()
                if delay > 0 and self._stop.wait(delay):
                    return
            ok, picture = self.capture.read()
            if not ok or picture is None:
                return
            self.pictures += 1
            self.process(picture, k * period)
            k += 1

    def start(self) -> Webcam:
        """Run on a thread of its own."""
        if self._thread is None:
            self._thread = threading.Thread(target=self.run, name="webcam", daemon=True)
            self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def close(self) -> None:
        """Stop the threads and release the camera and the detector."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        for t in (self._thread, self._reader):
            if t is not None:
                t.join(5.0)
        self._thread = self._reader = None
        try:
            self.capture.release()
        finally:
            close = getattr(self.detector, "close", None)
            if close is not None:
                close()


class LocalFeed:
    """Lead frames made in this process (the webcam) into the OSC receiver's thread.

    Each frame goes as a `/lead/joints` datagram over a loopback socket that the receiver
    reads beside its OSC port (`receiver.add_input(feed.input())`), from the fixed source
    WEBCAM_SOURCE and not subject to `--allow`.
    """

    def __init__(self) -> None:
        self._recv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._recv.bind(("127.0.0.1", 0))
        self._recv.setblocking(False)
        self._send = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._send.connect(self._recv.getsockname())
        self.errors = 0

    def input(self):
        """The receiver's side: an ExtraInput."""
        from dany.live.osc_in import ExtraInput

        return ExtraInput(self._recv, source=WEBCAM_SOURCE, trusted=True)

    def send(self, frame: LeadFrame) -> None:
        from dany.live.osc_out import encode_joints

        try:
            self._send.send(encode_joints(LEAD_ADDRESS, frame.frame, frame.time, frame.joints))
        except OSError:
            self.errors += 1

    def close(self) -> None:
        self._send.close()
