"""The orbit camera and the framing that keeps the couple in view.

Matrices are row-major numpy arrays; `Scene` hands GL their transposes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dany.engine.motion.skeleton import PELVIS


def _look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    f = target - eye
    f = f / np.linalg.norm(f)
    s = np.cross(f, up)
    s = s / max(np.linalg.norm(s), 1e-9)
    u = np.cross(s, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = s, u, -f
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def _perspective(fovy: float, aspect: float, near: float, far: float) -> np.ndarray:
    t = 1.0 / math.tan(fovy / 2)
    m = np.zeros((4, 4))
    m[0, 0], m[1, 1] = t / aspect, t
    m[2, 2], m[2, 3] = (far + near) / (near - far), 2 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


@dataclass
class Camera:
    """An orbit camera around a target: yaw/pitch in radians, distance in metres."""

    target: tuple[float, float, float] = (0.0, 0.9, 0.0)
    yaw: float = 0.0  # 0 looks along -z (the camera sits on +z)
    pitch: float = 0.25
    distance: float = 4.0
    fovy: float = math.radians(40)

    def eye(self) -> np.ndarray:
        """The camera position in world coordinates."""
        cp = math.cos(self.pitch)
        offset = np.array([cp * math.sin(self.yaw), math.sin(self.pitch), cp * math.cos(self.yaw)])
        return np.asarray(self.target, float) + self.distance * offset

    def view(self) -> np.ndarray:
        """World-to-camera matrix (4, 4), row-major."""
        return _look_at(self.eye(), np.asarray(self.target, float))

    def projection(self, aspect: float) -> np.ndarray:
        """Camera-to-clip matrix (4, 4); near/far scale with the distance so depth stays precise."""
        return _perspective(self.fovy, aspect, 0.02 * self.distance, 20 * self.distance + 30)

    def mvp(self, aspect: float) -> np.ndarray:
        """World-to-clip matrix (4, 4)."""
        return self.projection(aspect) @ self.view()

    def project(self, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """Pixel (column, row) of world points (N, 3) in an image of size (w, h), row 0 at the top."""
        w, h = size
        p = np.c_[np.asarray(points, float).reshape(-1, 3), np.ones(len(points))]
        clip = p @ self.mvp(w / h).T
        ndc = clip[:, :2] / clip[:, 3:4]
        return np.c_[(ndc[:, 0] + 1) / 2 * w, (1 - ndc[:, 1]) / 2 * h]

    def orbit(self, d_yaw: float, d_pitch: float) -> None:
        """Turn around the target; pitch stays between just above the floor and straight down."""
        self.yaw += d_yaw
        self.pitch = min(max(self.pitch + d_pitch, -0.1), 1.5)

    def zoom(self, factor: float) -> None:
        """Move towards (factor < 1) or away from the target."""
        self.distance = min(max(self.distance * factor, 0.3), 200.0)

    def pan(self, dx: float, dy: float) -> None:
        """Shift the target in the view plane by (dx, dy) in units of the distance."""
        v = self.view()
        right, up = v[0, :3], v[1, :3]
        t = np.asarray(self.target, float) + self.distance * (dx * right + dy * up)
        self.target = tuple(float(x) for x in t)

    def frame(self, points: np.ndarray, aspect: float, margin: float = 1.08) -> None:
        """Aim at the bounding box of points (N, 3) and back off until every point is in view."""
        if len(points) == 0:
            return
        lo, hi = points.min(axis=0), points.max(axis=0)
        self.target = tuple(float(x) for x in (lo + hi) / 2)
        v = self.view()
        rel = points - np.asarray(self.target)
        # along the camera's right, up and backward axes; a point at depth d - z must satisfy
        # |x| <= (d - z) tan(half fov x) and likewise for y
        x, y, z = np.abs(rel @ v[0, :3]), np.abs(rel @ v[1, :3]), rel @ v[2, :3]
        tan_y = math.tan(self.fovy / 2)
        need = np.maximum(margin * x / (tan_y * aspect), margin * y / tan_y) + z
        self.distance = max(float(need.max()), 0.5)


def fit_distance(radius: float, fovy: float, aspect: float, margin: float = 1.1) -> float:
    """Distance at which a sphere of this radius fills the narrower field of view."""
    half = min(fovy / 2, math.atan(math.tan(fovy / 2) * aspect))
    return max(margin * max(radius, 0.3) / math.sin(half), 0.5)


def side_yaw(lead: np.ndarray, partner: np.ndarray | None, troupe: np.ndarray | None = None) -> float:
    """Yaw that looks at the couple from the side, so neither dancer hides the other.

    A troupe (partners after the first, (..., P-1, 24, 3)) stands spread around the lead:
    seen from the side they would hide each other, so the camera looks along the lead's
    line to their middle instead, and they spread across the picture.
    """
    if partner is None:
        return 0.0
    partners = (
        partner[..., None, :, :] if troupe is None else np.concatenate([partner[..., None, :, :], troupe], -3)
    )
    d = np.nanmean(
        partners[..., PELVIS, :].reshape(-1, 3)
        - np.repeat(lead[..., PELVIS, :].reshape(-1, 3), partners.shape[-3], axis=0),
        axis=0,
    )
    if not np.isfinite(d).all() or math.hypot(d[0], d[2]) < 1e-3:
        return 0.0
    if troupe is not None and troupe.shape[-3] > 0:
        return math.atan2(d[0], d[2])  # along the line from the lead to the troupe's middle
    # the camera sits on the perpendicular of the line between the pelvises
    return math.atan2(d[2], -d[0])


class Framer:
    """Follows the couple: the target eases towards their centre, the radius grows at once.

    Growing at once and shrinking slowly keeps both dancers in view without the
    camera pumping in and out with every step.
    """

    def __init__(self, *, smoothing_s: float = 0.5, shrink_s: float = 2.0):
        self.smoothing_s = smoothing_s
        self.shrink_s = shrink_s
        self.center: np.ndarray | None = None
        self.radius = 0.0

    def update(self, points: np.ndarray, dt: float) -> tuple[np.ndarray, float] | None:
        """Feed this frame's joints; returns the smoothed (centre, radius), or None before any."""
        if len(points):
            lo, hi = points.min(axis=0), points.max(axis=0)
            center, radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2
            if self.center is None:
                self.center, self.radius = center, radius
            else:
                a = 1.0 - math.exp(-dt / self.smoothing_s)
                self.center = self.center + a * (center - self.center)
                lag = float(np.linalg.norm(center - self.center))
                b = 1.0 - math.exp(-dt / self.shrink_s)
                self.radius = max(radius + lag, self.radius + b * (radius + lag - self.radius))
        if self.center is None:
            return None
        return self.center, self.radius

    def apply(self, camera: Camera, aspect: float, *, fit: bool = True) -> None:
        """Point the camera at the current centre; with fit, set the distance too."""
        if self.center is None:
            return
        camera.target = tuple(float(x) for x in self.center)
        if fit:
            camera.distance = fit_distance(self.radius, camera.fovy, aspect)
