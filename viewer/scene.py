"""The couple as a moderngl scene: floor grid, two thick skeletons, aligned marker, text overlay.

A `Scene` owns the GPU resources of one context and draws a `ViewState` into the
framebuffer that is bound; the event loop, the context and the framebuffer belong
to the caller (window.py, offscreen.py). The camera lives in camera.py, the text
overlay in text.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import moderngl
import numpy as np

from dany.engine.motion.skeleton import BONES, HEAD, NUM_JOINTS, PELVIS
from dany.engine.runtime.controls import MAX_PARTNERS
from dany.viewer.camera import Camera
from dany.viewer.text import TextOverlay

LEAD_COLOR = (1.0, 0.52, 0.12)  # warm: orange
PARTNER_COLOR = (0.18, 0.48, 1.0)  # cool: blue
# a troupe's partners after the first: cool and distinct from the lead's orange and each other
TROUPE_COLORS = (
    (0.62, 0.36, 1.0),  # violet
    (0.10, 0.80, 0.80),  # teal
    (0.95, 0.35, 0.75),  # pink
    (0.55, 0.85, 0.20),  # lime
    (0.85, 0.85, 0.95),  # white
    (0.30, 0.30, 0.85),  # indigo
    (0.95, 0.85, 0.25),  # yellow
)
ALIGNED_COLOR = (0.25, 0.95, 0.35)  # green ring under the partner on aligned units
BACKGROUND = (0.07, 0.07, 0.09)
FLOOR_COLOR = (0.19, 0.19, 0.22)
GRID_COLOR = (0.36, 0.36, 0.42)

JOINT_RADIUS = 0.035  # metres
HEAD_RADIUS = 0.09
BONE_RADIUS = 0.022
GRID_HALF = 10.0  # the grid spans 20 m x 20 m around the camera target
GRID_STEP = 0.5
RING_RADII = (0.38, 0.46)


@dataclass
class ViewState:
    """What one drawn frame shows; any field may be missing (None)."""

    lead: np.ndarray | None = None  # (24, 3) metres, y up
    partner: np.ndarray | None = None  # (24, 3)
    troupe: tuple[np.ndarray, ...] = ()  # a troupe's partners after the first, (24, 3) each
    aligned: bool = False
    lam: float | None = None
    frame: int | None = None
    num_frames: int | None = None
    time: float | None = None  # seconds
    latency_ms: float | None = None
    tempo_bpm: float | None = None  # the music's tracked tempo, live
    forecast_error_mm: float | None = None  # live, forecasting: the last forecast's error
    paused: bool = False
    note: str = ""  # extra overlay text, e.g. "follow"

    def points(self) -> np.ndarray:
        """All finite joints of both dancers, (N, 3); empty when nobody is there."""
        parts = [p for p in (self.lead, self.partner, *self.troupe) if p is not None]
        if not parts:
            return np.zeros((0, 3), np.float32)
        pts = np.concatenate([np.asarray(p, np.float32).reshape(-1, 3) for p in parts])
        return pts[np.isfinite(pts).all(axis=1)]

    def overlay_lines(self) -> list[str]:
        """The text overlay: lambda, frame/time, latency when live."""
        first = []
        if self.lam is not None:
            first.append(f"λ {self.lam:.2f}")
        if self.frame is not None:
            total = f"/{self.num_frames}" if self.num_frames else ""
            first.append(f"frame {self.frame}{total}")
        if self.time is not None:
            first.append(f"{self.time:.2f} s")
        second = []
        if self.latency_ms is not None:
            second.append(f"latency {self.latency_ms:.0f} ms")
        if self.tempo_bpm is not None:
            second.append(f"{self.tempo_bpm:.0f} BPM")
        if self.forecast_error_mm is not None:
            second.append(f"forecast {self.forecast_error_mm:.0f} mm")
        if self.aligned:
            second.append("aligned")
        if self.paused:
            second.append("paused")
        if self.note:
            second.append(self.note)
        return [line for line in ("   ".join(first), "   ".join(second)) if line]


@dataclass
class Clip:
    """A recorded couple: per-frame joints, the aligned flags and the frame rate."""

    lead: np.ndarray  # (T, 24, 3)
    fps: float
    partner: np.ndarray | None = None  # (T, 24, 3)
    aligned: np.ndarray | None = None  # (T,) bool
    lam: float | None = None
    troupe: np.ndarray | None = None  # (T, P-1, 24, 3)

    def __len__(self) -> int:
        return int(self.lead.shape[0])

    def state(self, i: int, **extra) -> ViewState:
        """The view of frame i (clamped to the clip)."""
        i = min(max(int(i), 0), len(self) - 1)
        return ViewState(
            lead=self.lead[i],
            partner=None if self.partner is None else self.partner[i],
            troupe=() if self.troupe is None else tuple(self.troupe[i]),
            aligned=bool(self.aligned[i]) if self.aligned is not None else False,
            lam=self.lam,
            frame=i,
            num_frames=len(self),
            time=i / self.fps,
            **extra,
        )

    def points(self) -> np.ndarray:
        """Every finite joint of the whole clip, (N, 3)."""
        parts = [self.lead] + [p for p in (self.partner, self.troupe) if p is not None]
        pts = np.concatenate([p.reshape(-1, 3) for p in parts]).astype(np.float32)
        return pts[np.isfinite(pts).all(axis=1)]


def _on_sphere(theta: float, phi: float) -> tuple[float, float, float]:
    return (math.sin(theta) * math.cos(phi), math.cos(theta), math.sin(theta) * math.sin(phi))


def _sphere(slices: int = 10, stacks: int = 6) -> np.ndarray:
    """Unit sphere triangles, (N, 3) positions that are also the normals."""
    tri = []
    for i in range(stacks):
        t0, t1 = math.pi * i / stacks, math.pi * (i + 1) / stacks
        for j in range(slices):
            p0, p1 = 2 * math.pi * j / slices, 2 * math.pi * (j + 1) / slices
            a, b = _on_sphere(t0, p0), _on_sphere(t1, p0)
            c, d = _on_sphere(t1, p1), _on_sphere(t0, p1)
            tri += [a, b, c, a, c, d]
    return np.asarray(tri, np.float32)


def _cylinder(segments: int = 10) -> np.ndarray:
    """Open unit cylinder along z from 0 to 1, radius 1: rows of (position, normal)."""
    rows = []
    for j in range(segments):
        a0, a1 = 2 * math.pi * j / segments, 2 * math.pi * (j + 1) / segments
        c0, s0, c1, s1 = math.cos(a0), math.sin(a0), math.cos(a1), math.sin(a1)
        quad = [(c0, s0, 0), (c1, s1, 0), (c1, s1, 1), (c0, s0, 0), (c1, s1, 1), (c0, s0, 1)]
        rows += [(x, y, z, x, y, 0.0) for x, y, z in quad]
    return np.asarray(rows, np.float32)


def _grid() -> np.ndarray:
    """Grid lines on the floor around the origin, (N, 3) pairs of endpoints."""
    ticks = np.arange(-GRID_HALF, GRID_HALF + 1e-6, GRID_STEP)
    lines = []
    for t in ticks:
        lines += [(t, 0, -GRID_HALF), (t, 0, GRID_HALF), (-GRID_HALF, 0, t), (GRID_HALF, 0, t)]
    return np.asarray(lines, np.float32)


def _ring(inner: float, outer: float, segments: int = 48) -> np.ndarray:
    """A flat annulus on the floor, triangles (N, 3)."""
    tri = []
    for j in range(segments):
        a0, a1 = 2 * math.pi * j / segments, 2 * math.pi * (j + 1) / segments
        i0 = (inner * math.cos(a0), 0, inner * math.sin(a0))
        i1 = (inner * math.cos(a1), 0, inner * math.sin(a1))
        o0 = (outer * math.cos(a0), 0, outer * math.sin(a0))
        o1 = (outer * math.cos(a1), 0, outer * math.sin(a1))
        tri += [i0, o0, o1, i0, o1, i1]
    return np.asarray(tri, np.float32)


_LIT_FRAG = """
#version 330
in vec3 v_normal;
in vec3 v_color;
out vec4 f_color;
void main() {
    // a headlight from above left: enough shading to read depth, the hue stays the dancer's
    vec3 light = normalize(vec3(-0.3, 0.6, 0.75));
    float diffuse = max(dot(normalize(v_normal), light), 0.0);
    f_color = vec4(v_color * (0.4 + 0.6 * diffuse), 1.0);
}
"""

_BONE_VERT = """
#version 330
uniform mat4 u_mvp;
uniform mat4 u_view;
in vec3 in_pos;
in vec3 in_normal;
in vec3 i_a;
in vec3 i_b;
in float i_radius;
in vec3 i_color;
out vec3 v_normal;
out vec3 v_color;
void main() {
    vec3 axis = i_b - i_a;
    float len = length(axis);
    vec3 w = len > 1e-6 ? axis / len : vec3(0.0, 1.0, 0.0);
    vec3 helper = abs(w.y) < 0.99 ? vec3(0.0, 1.0, 0.0) : vec3(1.0, 0.0, 0.0);
    vec3 u = normalize(cross(helper, w));
    vec3 v = cross(w, u);
    vec3 world = i_a + i_radius * (u * in_pos.x + v * in_pos.y) + w * (in_pos.z * len);
    gl_Position = u_mvp * vec4(world, 1.0);
    v_normal = mat3(u_view) * (u * in_normal.x + v * in_normal.y + w * in_normal.z);
    v_color = i_color;
}
"""

_JOINT_VERT = """
#version 330
uniform mat4 u_mvp;
uniform mat4 u_view;
in vec3 in_pos;
in vec3 i_center;
in float i_radius;
in vec3 i_color;
out vec3 v_normal;
out vec3 v_color;
void main() {
    gl_Position = u_mvp * vec4(i_center + i_radius * in_pos, 1.0);
    v_normal = mat3(u_view) * in_pos;
    v_color = i_color;
}
"""

_FLAT_VERT = """
#version 330
uniform mat4 u_mvp;
uniform vec3 u_offset;
in vec3 in_pos;
void main() {
    gl_Position = u_mvp * vec4(in_pos + u_offset, 1.0);
}
"""

_FLAT_FRAG = """
#version 330
uniform vec4 u_color;
out vec4 f_color;
void main() {
    f_color = u_color;
}
"""
MAX_DANCERS = 1 + MAX_PARTNERS  # the lead and a whole troupe


def _stack(rows: list[np.ndarray], width: int) -> np.ndarray:
    return np.concatenate(rows).astype(np.float32) if rows else np.zeros((0, width), np.float32)


class Scene:
    """GPU resources of the couple on one moderngl context; `render(state)` draws a frame."""

    def __init__(self, ctx: moderngl.Context, *, camera: Camera | None = None):
        self.ctx = ctx
        self.camera = camera or Camera()
        self.show_text = True
        self._bones = np.asarray(BONES, np.int64)  # (23, 2) child, parent
        self._owned: list = []  # everything created here, released together

        self.lit_bone = self._own(ctx.program(vertex_shader=_BONE_VERT, fragment_shader=_LIT_FRAG))
        self.lit_joint = self._own(ctx.program(vertex_shader=_JOINT_VERT, fragment_shader=_LIT_FRAG))
        self.flat = self._own(ctx.program(vertex_shader=_FLAT_VERT, fragment_shader=_FLAT_FRAG))

        n_bones, n_joints = MAX_DANCERS * len(BONES), MAX_DANCERS * NUM_JOINTS
        self.bone_inst = self._own(ctx.buffer(reserve=n_bones * 10 * 4, dynamic=True))
        self.joint_inst = self._own(ctx.buffer(reserve=n_joints * 7 * 4, dynamic=True))
        self.bone_vao = self._vao(
            self.lit_bone,
            (_cylinder(), "3f 3f", "in_pos", "in_normal"),
            (self.bone_inst, "3f 3f 1f 3f/i", "i_a", "i_b", "i_radius", "i_color"),
        )
        self.joint_vao = self._vao(
            self.lit_joint,
            (_sphere(), "3f", "in_pos"),
            (self.joint_inst, "3f 1f 3f/i", "i_center", "i_radius", "i_color"),
        )
        floor = np.array([[-1, 0, -1], [1, 0, -1], [-1, 0, 1], [1, 0, 1]], np.float32) * GRID_HALF
        self.floor_vao = self._vao(self.flat, (floor, "3f", "in_pos"))
        self.grid_vao = self._vao(self.flat, (_grid() + np.float32([0, 0.002, 0]), "3f", "in_pos"))
        self.ring_vao = self._vao(self.flat, (_ring(*RING_RADII) + np.float32([0, 0.004, 0]), "3f", "in_pos"))
        self.text = TextOverlay(ctx)

    def _own(self, obj):
        self._owned.append(obj)
        return obj

    def _vao(self, prog: moderngl.Program, *layouts) -> moderngl.VertexArray:
        """A vertex array over buffers; numpy arrays in the layouts become static buffers."""
        content = []
        for data, fmt, *names in layouts:
            buf = self._own(self.ctx.buffer(data.tobytes())) if isinstance(data, np.ndarray) else data
            content.append((buf, fmt, *names))
        return self._own(self.ctx.vertex_array(prog, content))

    def _instances(self, state: ViewState) -> tuple[np.ndarray, np.ndarray]:
        """Per-instance rows for bones (a, b, radius, colour) and joints (centre, radius, colour)."""
        bones, joints = [], []
        dancers = [(state.lead, LEAD_COLOR), (state.partner, PARTNER_COLOR)]
        dancers += [(pose, TROUPE_COLORS[i % len(TROUPE_COLORS)]) for i, pose in enumerate(state.troupe)]
        for pose, color in dancers[:MAX_DANCERS]:
            if pose is None:
                continue
            pose = np.asarray(pose, np.float32).reshape(NUM_JOINTS, 3)
            ok = np.isfinite(pose).all(axis=1)
            radius = np.full(NUM_JOINTS, JOINT_RADIUS, np.float32)
            radius[HEAD] = HEAD_RADIUS
            keep = ok[self._bones].all(axis=1)
            child, parent = self._bones[keep, 0], self._bones[keep, 1]
            n = len(child)
            bones.append(np.c_[pose[parent], pose[child], np.full(n, BONE_RADIUS), np.tile(color, (n, 1))])
            joints.append(np.c_[pose[ok], radius[ok], np.tile(color, (int(ok.sum()), 1))])
        return _stack(bones, 10), _stack(joints, 7)

    def render(self, state: ViewState, size: tuple[int, int]) -> None:
        """Draw state into the bound framebuffer, whose size is (w, h)."""
        ctx, cam = self.ctx, self.camera
        w, h = size
        ctx.viewport = (0, 0, w, h)
        ctx.clear(*BACKGROUND, 1.0, depth=1.0)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)
        mvp = cam.mvp(w / h).astype(np.float32)
        view = cam.view().astype(np.float32)
        # GL reads matrices column-major: hand it the transpose of our row-major ones
        mvp_bytes, view_bytes = mvp.T.tobytes(), view.T.tobytes()

        self.flat["u_mvp"].write(mvp_bytes)
        # the floor follows the target in whole grid steps, so lines stay put in the world
        tx, _, tz = cam.target
        snap = GRID_STEP
        self.flat["u_offset"].value = (round(tx / snap) * snap, 0.0, round(tz / snap) * snap)
        self.flat["u_color"].value = (*FLOOR_COLOR, 1.0)
        self.floor_vao.render(moderngl.TRIANGLE_STRIP)
        self.flat["u_color"].value = (*GRID_COLOR, 1.0)
        self.grid_vao.render(moderngl.LINES)

        if state.aligned and state.partner is not None:
            root = np.asarray(state.partner, np.float32).reshape(NUM_JOINTS, 3)[PELVIS]
            if np.isfinite(root).all():
                self.flat["u_offset"].value = (float(root[0]), 0.0, float(root[2]))
                self.flat["u_color"].value = (*ALIGNED_COLOR, 1.0)
                self.ring_vao.render(moderngl.TRIANGLES)

        bones, joints = self._instances(state)
        for prog in (self.lit_bone, self.lit_joint):
            prog["u_mvp"].write(mvp_bytes)
            prog["u_view"].write(view_bytes)
        if len(bones):
            self.bone_inst.write(bones.tobytes())
            self.bone_vao.render(moderngl.TRIANGLES, instances=len(bones))
        if len(joints):
            self.joint_inst.write(joints.tobytes())
            self.joint_vao.render(moderngl.TRIANGLES, instances=len(joints))

        if self.show_text:
            self.text.draw(state.overlay_lines(), size)

    def release(self) -> None:
        """Free the GPU resources (the context stays the caller's)."""
        self.text.release()
        for obj in reversed(self._owned):
            obj.release()
        self._owned.clear()
