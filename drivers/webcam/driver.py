"""The webcam driver: frames from cv2.VideoCapture; FACS blendshape weights and head and eye pose from MediaPipe's
models (run in LiteRT) and its canonical face.

``onmodel drive webcam --source SRC [--size 640x480] [--fps 30] [--fov 60] [--calibrate]``. SRC is a V4L2 device
(an index such as ``0`` or a path such as ``/dev/video0``), a video file (played at its own frame rate, a stand-in for a
camera in tests and demos) or a stream URL (``rtsp://…``, ``http://…``). A camera that is absent or stops
delivering frames is a DeviceError, so the host's hot-plug retry applies; a file that ends ends the driver (or
starts over with ``--loop``).

Per frame: capture (resized to ``--size`` when the source differs) → track or detect the face → 478 landmarks → 52
scores and the head and eye pose (:mod:`~onmodel.drivers.webcam.tracker`) → the user's neutral calibration (rest
values and rest pose), if any → One Euro smoothing of the pose → face-lost hold/ease of both. The driver declares the
51 channels MediaPipe estimates: ``tongueOut`` has no score, so it is left to other devices.
"""

from __future__ import annotations

import argparse
import logging
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from onmodel.drivers.base import Driver, DriverFrame
from onmodel.drivers.common import Deadline
from onmodel.drivers.webcam.calibration import NeutralCalibration
from onmodel.drivers.webcam.facelost import EASE_S, HOLD_S, FaceLostHold, FaceState
from onmodel.drivers.webcam.models import DEFAULT_TASK, load_face_models
from onmodel.drivers.webcam.pose import DEFAULT_FOV_DEG
from onmodel.drivers.webcam.pose_filter import PoseFilter
from onmodel.drivers.webcam.tracker import FaceTracker
from onmodel.errors import ConfigError, DeviceError
from onmodel.pose import Pose
from onmodel.schema import ARKIT_NAMES, INDEX

log = logging.getLogger(__name__)

#: Every channel but tongueOut, which MediaPipe's blendshape model does not estimate.
WEBCAM_CHANNELS: tuple[str, ...] = tuple(n for n in ARKIT_NAMES if n != "tongueOut")
_CHANNEL_INDEX = np.array([INDEX[n] for n in WEBCAM_CHANNELS])
DEFAULT_SIZE = (640, 480)
DEFAULT_FPS = 30.0
#: Frames of neutral face that make a calibration (about a second at 30 fps).
CALIBRATION_FRAMES = 30


@dataclass(frozen=True)
class Source:
    """Where frames come from: ``kind`` is "device", "file" or "stream"; ``target`` what cv2.VideoCapture opens."""

    kind: str
    target: int | str

    @property
    def live(self) -> bool:
        """Whether frames arrive in real time (a camera or stream), rather than being read from a file."""
        return self.kind != "file"


def parse_source(text: str) -> Source:
    """A device index or /dev/videoN, a stream URL, or an existing video file; ConfigError otherwise."""
    if re.fullmatch(r"\d+", text):
        return Source("device", int(text))
    if re.fullmatch(r"/dev/video\d+", text):
        return Source("device", text)
    if "://" in text:
        return Source("stream", text)
    path = Path(text)
    if not path.is_file():
        raise ConfigError(f"--source {text!r}: no such video file (give a device index, /dev/videoN, a video file "
                          "or a stream URL)")
    return Source("file", str(path))


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` → (640, 480); ConfigError otherwise."""
    match = re.fullmatch(r"(\d+)[x×](\d+)", text.strip())
    if not match or min(int(match[1]), int(match[2])) < 16:
        raise ConfigError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 640x480")
    return int(match[1]), int(match[2])


class WebcamDriver(Driver):
    """FACS blendshapes and head and eye pose from a camera, video file or stream."""

    name = "webcam"
    description = "webcam FACS estimation (MediaPipe face landmarker models in LiteRT, head and eye pose)"
    channels = WEBCAM_CHANNELS
    intent = "estimated"  # a model reads the face off the image: noisy, to be denoised

    def __init__(self, source: Source | str, *, size: tuple[int, int] = DEFAULT_SIZE, fps: float = DEFAULT_FPS,
                 calibrate: bool = False, calibration_path: str | Path | None = None, loop: bool = False,
                 pace: bool = True, hold_s: float = HOLD_S, ease_s: float = EASE_S, threads: int = 1,
                 task: str | Path | None = None, fov_deg: float = DEFAULT_FOV_DEG) -> None:
        self.source = parse_source(source) if isinstance(source, str) else source
        self.size, self.fps = size, fps
        self.loop, self.pace = loop, pace
        self.calibrate = calibrate
        self.calibration_path = Path(calibration_path) if calibration_path is not None else None
        self.calibration = NeutralCalibration()
        if self.calibration_path is not None and not calibrate:
            self.calibration = NeutralCalibration.load(self.calibration_path)
        self.hold = FaceLostHold(hold_s=hold_s, ease_s=ease_s)
        self.smooth = PoseFilter()
        self.fov_deg = fov_deg
        self.capture_s = 0.0  # the last frame's read + resize; the tracker's ``times`` hold the other stages
        self.pose_s = 0.0  # the last frame's pose estimate, calibration and smoothing
        self.rate_hz = fps if self.source.live else None  # a file's own rate is known once it is open
        self._threads = threads
        self._task = task
        self.tracker: FaceTracker | None = None  # after open; its ``times`` hold the last frame's stage times
        self._cap: cv2.VideoCapture | None = None
        self._neutral: list[np.ndarray] = []
        self._neutral_poses: list[Pose] = []
        self._next_due = 0.0
        self._period = 0.0

    # -- configuration -------------------------------------------------------------------------------------------

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("webcam")
        g.add_argument("--source", required=True, metavar="SRC",
                       help="a V4L2 camera (index such as 0, or /dev/videoN), a video file (played at its own frame "
                            "rate), or a stream URL (rtsp://..., http://...)")
        g.add_argument("--size", default="640x480", metavar="WxH",
                       help="frame size to capture and estimate at (default: %(default)s)")
        g.add_argument("--fps", type=float, default=DEFAULT_FPS,
                       help="camera frame rate to ask for; a video file plays at its own (default: %(default)s)")
        g.add_argument("--fov", type=float, default=DEFAULT_FOV_DEG, metavar="DEG",
                       help="the camera's horizontal field of view, for the head pose (default: %(default)s)")
        g.add_argument("--calibrate", action="store_true",
                       help=f"first capture your neutral face and rest pose ({CALIBRATION_FRAMES} frames: face the "
                            "screen as you normally sit, look at the camera, relax), then rescale every channel from "
                            "those rest values and give the pose relative to that rest pose")
        g.add_argument("--calibration", metavar="FILE",
                       help="neutral calibration file: written by --calibrate, read otherwise")
        g.add_argument("--loop", action="store_true", help="start a video file over when it ends")
        g.add_argument("--hold", type=float, default=HOLD_S, metavar="S",
                       help="when the face is lost, hold the last weights this long (default: %(default)s)")
        g.add_argument("--ease", type=float, default=EASE_S, metavar="S",
                       help="then ease to neutral over this long (default: %(default)s)")
        g.add_argument("--threads", type=int, default=1,
                       help="CPU threads for the networks and OpenCV (default: %(default)s, one core)")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> WebcamDriver:
        if args.fps <= 0:
            raise ConfigError(f"--fps must be positive, got {args.fps}")
        if args.hold < 0 or args.ease < 0:
            raise ConfigError("--hold and --ease must be >= 0")
        if not 1 <= args.fov <= 170:
            raise ConfigError(f"--fov must be between 1 and 170 degrees, got {args.fov}")
        return cls(parse_source(args.source), size=parse_size(args.size), fps=args.fps, calibrate=args.calibrate,
                   calibration_path=args.calibration, loop=args.loop, hold_s=args.hold, ease_s=args.ease,
                   threads=max(args.threads, 1), fov_deg=args.fov)

    # -- hooks ---------------------------------------------------------------------------------------------------

    def _open(self) -> None:
        cv2.setNumThreads(self._threads)
        # OpenCV warns on stderr at every failed open; the host's retry loop says it once, in our words.
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        if self.tracker is None:  # the networks outlive a replug
            models = load_face_models(self._task or DEFAULT_TASK, threads=self._threads)
            self.tracker = FaceTracker(models, fov_deg=self.fov_deg)
        self.tracker.reset()
        cap = self._capture()
        if not cap.isOpened():
            cap.release()
            raise DeviceError(f"webcam: cannot open {self.source.kind} {self.source.target!r}"
                              + (" (no camera there?)" if self.source.kind == "device" else ""))
        if self.source.live:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.size[0])
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.size[1])
            cap.set(cv2.CAP_PROP_FPS, self.fps)
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the newest frame, not one queued behind a slow frame
            self.rate_hz = cap.get(cv2.CAP_PROP_FPS) or self.fps
            self._period = 0.0  # a camera paces itself
        else:
            file_fps = cap.get(cv2.CAP_PROP_FPS)
            self.rate_hz = file_fps if file_fps and file_fps > 0 else self.fps
            self._period = 1.0 / self.rate_hz if self.pace else 0.0
        self._cap = cap
        self._next_due = time.monotonic()
        if self.calibrate:
            self._neutral, self._neutral_poses = [], []
            log.warning("calibrating: look at the camera with a relaxed, neutral face")
        log.info("webcam: %s %r at %dx%d", self.source.kind, self.source.target, *self.size)

    def _capture(self) -> cv2.VideoCapture:
        if self.source.kind == "device":
            backend = cv2.CAP_V4L2 if sys.platform.startswith("linux") else cv2.CAP_ANY
            return cv2.VideoCapture(self.source.target, backend)
        return cv2.VideoCapture(self.source.target, cv2.CAP_FFMPEG)

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def _read(self, timeout: float | None) -> DriverFrame | None:
        deadline = Deadline(timeout)
        while True:
            if self._period:
                wait = self._next_due - time.monotonic()
                if deadline.before(self._next_due):
                    time.sleep(deadline.left() or 0.0)
                    return None
                if wait > 0:
                    time.sleep(wait)
                self._next_due = max(self._next_due + self._period, time.monotonic() - self._period)
            frame, t_capture_ns = self._grab()
            face = self._estimate(frame)
            if face is not None:
                values = dict(zip(WEBCAM_CHANNELS, face.weights[_CHANNEL_INDEX].tolist(), strict=True))
                return DriverFrame(values=values, t_capture_ns=t_capture_ns, pose=face.pose)
            if deadline.passed():
                return None

    # -- per frame -----------------------------------------------------------------------------------------------

    def _grab(self) -> tuple[np.ndarray, int]:
        assert self._cap is not None and self.tracker is not None  # open
        t0 = time.perf_counter()
        ok, frame = self._cap.read()
        t_capture_ns = time.time_ns()
        if not ok and not self.source.live and self.loop:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            self.tracker.reset()
            ok, frame = self._cap.read()
        if not ok:
            if self.source.live:
                raise DeviceError(f"webcam: {self.source.kind} {self.source.target!r} stopped delivering frames")
            raise EOFError(f"webcam: end of {self.source.target}")
        if (frame.shape[1], frame.shape[0]) != self.size:
            frame = cv2.resize(frame, self.size, interpolation=cv2.INTER_AREA)
        self.capture_s = time.perf_counter() - t0
        return frame, t_capture_ns

    def _estimate(self, frame: np.ndarray) -> FaceState | None:
        """The face to publish for this frame, or None (calibrating, or nothing new while the face is lost)."""
        assert self.tracker is not None  # open
        estimate = self.tracker.process(frame)
        now = time.monotonic()
        if self.calibrate and estimate is not None and len(self._neutral) < CALIBRATION_FRAMES:
            self._neutral.append(estimate.weights)
            self._neutral_poses.append(estimate.pose)
            if len(self._neutral) < CALIBRATION_FRAMES:
                return None
            self.calibration = NeutralCalibration.from_frames(np.stack(self._neutral), self._neutral_poses)
            self.calibrate = False  # once per run, not again after a replug
            log.warning("calibrated: neutral face and rest pose captured")
            if self.calibration_path is not None:
                self.calibration.save(self.calibration_path)
        face = None
        if estimate is not None:
            t0 = time.perf_counter()
            pose = self.smooth(self.calibration.pose.apply(estimate.pose), now)
            self.pose_s = self.tracker.times.pose + time.perf_counter() - t0
            face = FaceState(self.calibration.apply(estimate.weights), pose)
        return self.hold.update(face, now)
