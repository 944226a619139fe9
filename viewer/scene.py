"""The couple as a moderngl scene: floor grid, two thick skeletons, aligned marker, text overlay.

A `Scene` owns the GPU resources of one context and draws a `ViewState` into the
framebuffer that is bound; the event loop, the context and the framebuffer belong
to the caller (window.py, offscreen.py).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import moderngl
import numpy as np

from engine.skeleton import BONES, HEAD, NUM_JOINTS, PELVIS

LEAD_COLOR = (1.0, 0.52, 0.12)  # warm: orange
PARTNER_COLOR = (0.18, 0.48, 1.0)  # cool: blue
ALIGNED_COLOR = (0.25, 0.95, 0.35)  # green ring under the partner on aligned units
BACKGROUND = (0.07, 0.07, 0.09)
FLOOR_COLOR = (0.19, 0.19, 0.22)
GRID_COLOR = (0.36, 0.36, 0.42)
TEXT_COLOR = (235, 235, 235)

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
    aligned: bool = False
    lam: float | None = None
    frame: int | None = None
    num_frames: int | None = None
    time: float | None = None  # seconds
    latency_ms: float | None = None
    paused: bool = False
    note: str = ""  # extra overlay text, e.g. "follow"

    def points(self) -> np.ndarray:
        """All finite joints of both dancers, (N, 3); empty when nobody is there."""
        parts = [p for p in (self.lead, self.partner) if p is not None]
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

    def __len__(self) -> int:
        return int(self.lead.shape[0])

    def state(self, i: int, **extra) -> ViewState:
        """The view of frame i (clamped to the clip)."""
        i = min(max(int(i), 0), len(self) - 1)
        return ViewState(
            lead=self.lead[i],
            partner=None if self.partner is None else self.partner[i],
            aligned=bool(self.aligned[i]) if self.aligned is not None else False,
            lam=self.lam,
            frame=i,
            num_frames=len(self),
            time=i / self.fps,
            **extra,
        )

    def points(self) -> np.ndarray:
        """Every finite joint of the whole clip, (N, 3)."""
        parts = [self.lead] + ([self.partner] if self.partner is not None else [])
        pts = np.concatenate([p.reshape(-1, 3) for p in parts]).astype(np.float32)
        return pts[np.isfinite(pts).all(axis=1)]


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


def side_yaw(lead: np.ndarray, partner: np.ndarray | None) -> float:
    """Yaw that looks at the couple from the side, so neither dancer hides the other."""
    if partner is None:
        return 0.0
    d = np.nanmean(partner[..., PELVIS, :].reshape(-1, 3) - lead[..., PELVIS, :].reshape(-1, 3), axis=0)
    if not np.isfinite(d).all() or math.hypot(d[0], d[2]) < 1e-3:
        return 0.0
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

_TEXT_VERT = """
#version 330
uniform vec2 u_size;  // viewport in pixels
in vec2 in_pos;  // pixels from the top left
in vec2 in_uv;
in vec4 in_color;
out vec2 v_uv;
out vec4 v_color;
void main() {
    v_uv = in_uv;
    v_color = in_color;
    gl_Position = vec4(2.0 * in_pos.x / u_size.x - 1.0, 1.0 - 2.0 * in_pos.y / u_size.y, 0.0, 1.0);
}
"""

_TEXT_FRAG = """
#version 330
uniform sampler2D u_atlas;  // glyph coverage in the red channel
in vec2 v_uv;
in vec4 v_color;
out vec4 f_color;
void main() {
    f_color = vec4(v_color.rgb, v_color.a * texture(u_atlas, v_uv).r);
}
"""

MAX_DANCERS = 2


def _stack(rows: list[np.ndarray], width: int) -> np.ndarray:
    return np.concatenate(rows).astype(np.float32) if rows else np.zeros((0, width), np.float32)


GLYPHS = "".join(chr(c) for c in range(32, 127)) + "λ·"
MAX_TEXT_CHARS = 256


def _quad(x0, y0, x1, y1, u0, u1, color) -> list[tuple]:
    """Two triangles of a screen rectangle with its atlas columns u0..u1."""
    a, b, c, d = (x0, y0, u0, 0), (x1, y0, u1, 0), (x1, y1, u1, 1), (x0, y1, u0, 1)
    return [(*corner, *color) for corner in (a, b, c, a, c, d)]


class TextOverlay:
    """Text from a glyph atlas (matplotlib's DejaVu Sans rasterised by PIL once per size).

    Rasterising a whole string each frame costs milliseconds on a software renderer;
    an atlas makes a changing frame counter one small buffer write.
    """

    def __init__(self, ctx: moderngl.Context):
        self.ctx = ctx
        self.prog = ctx.program(vertex_shader=_TEXT_VERT, fragment_shader=_TEXT_FRAG)
        # two triangles per glyph plus the backdrop, 8 floats per vertex
        self.vbo = ctx.buffer(reserve=(MAX_TEXT_CHARS + 1) * 6 * 8 * 4, dynamic=True)
        self.vao = ctx.vertex_array(self.prog, [(self.vbo, "2f 2f 4f", "in_pos", "in_uv", "in_color")])
        self.atlas: moderngl.Texture | None = None
        self._px = 0
        self._glyphs: dict[str, tuple[float, float, float]] = {}  # char -> (u0, u1, advance px)
        self._line_px = 0

    def release(self) -> None:
        """Free the overlay's GPU resources."""
        for obj in (self.vao, self.vbo, self.prog, self.atlas):
            if obj is not None:
                obj.release()
        self.atlas = None

    def _build_atlas(self, px: int) -> None:
        import matplotlib
        from PIL import Image, ImageDraw, ImageFont

        path = os.path.join(matplotlib.get_data_path(), "fonts", "ttf", "DejaVuSans.ttf")
        font = ImageFont.truetype(path, px)
        ascent, descent = font.getmetrics()
        height = ascent + descent
        advances = [font.getlength(c) for c in GLYPHS]
        cells = [int(math.ceil(a)) + 2 for a in advances]
        # a solid block at the start serves the backdrop
        width = 4 + sum(cells)
        image = Image.new("L", (width, height), 0)
        draw = ImageDraw.Draw(image)
        draw.rectangle((0, 0, 3, height - 1), fill=255)
        x = 4
        self._glyphs = {"\0": (0.5 / width, 3.5 / width, 0.0)}
        for c, adv, cell in zip(GLYPHS, advances, cells, strict=True):
            draw.text((x, 0), c, font=font, fill=255)
            self._glyphs[c] = (x / width, (x + adv) / width, adv)
            x += cell
        if self.atlas is not None:
            self.atlas.release()
        self.atlas = self.ctx.texture(image.size, 1, image.tobytes(), alignment=1)
        self.atlas.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._px, self._line_px = px, height

    def _quads(self, lines: list[str]) -> np.ndarray:
        """Vertex rows (x, y, u, v, r, g, b, a): the backdrop first, then every glyph."""
        pad = self._px // 2
        step = int(self._line_px * 1.15)
        fg = (*(c / 255 for c in TEXT_COLOR), 1.0)
        glyphs, right = [], 0.0
        for k, line in enumerate(lines):
            x, y = 2.0 * pad, pad + k * step + pad / 2
            for c in line[:MAX_TEXT_CHARS]:
                u0, u1, adv = self._glyphs.get(c, self._glyphs["?"])
                glyphs += _quad(round(x), y, round(x) + adv, y + self._line_px, u0, u1, fg)
                x += adv
            right = max(right, x)
        u0, u1, _ = self._glyphs["\0"]
        bottom = pad + len(lines) * step + pad
        backdrop = _quad(pad, pad, right + pad, bottom, u0, u1, (0.0, 0.0, 0.0, 0.45))
        return np.asarray(backdrop + glyphs[: MAX_TEXT_CHARS * 6], np.float32)

    def draw(self, lines: list[str], size: tuple[int, int]) -> None:
        """Draw lines of text at the top left of a viewport of size (w, h)."""
        if not lines:
            return
        px = max(10, size[1] // 36)
        if px != self._px:
            self._build_atlas(px)
        verts = self._quads(lines)
        self.vbo.write(verts.tobytes())
        self.prog["u_size"].value = tuple(float(v) for v in size)
        self.atlas.use(0)
        self.ctx.enable(moderngl.BLEND)
        self.ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        self.ctx.disable(moderngl.DEPTH_TEST)
        self.vao.render(moderngl.TRIANGLES, vertices=len(verts))
        self.ctx.disable(moderngl.BLEND)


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
        for pose, color in ((state.lead, LEAD_COLOR), (state.partner, PARTNER_COLOR)):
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
