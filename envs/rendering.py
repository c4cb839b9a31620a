"""Frames of a planar n-link arm against frictionless walls, drawn with Pillow (no OpenGL).

:class:`ArmRenderer` turns a state ``theta`` (and optionally the reference point, the desired
point, the contact forces, the time and the controller phase) into an ``(height, width, 3)``
uint8 RGB array, the ``render_mode="rgb_array"`` frame of a Gymnasium env. What does not move
(the walls with their hatched forbidden side and the target circle X^nc) is drawn once at
construction; a frame copies that background and draws the arm, the markers and the force
arrows on it (about 1 ms per 480 x 480 frame, about 2 ms with ``supersample=2``).

:class:`HumanWindow` shows frames in a matplotlib window (``render_mode="human"``); it imports
``matplotlib.pyplot`` only when it first shows a frame.

World coordinates are metres, x to the right and y up, the arm's base at the origin. Pixel
coordinates ``(u, v)`` are continuous: u to the right, v down, and the pixel in row ``i`` and
column ``j`` covers ``j <= u < j + 1``, ``i <= v < i + 1``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import Enum

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from controllers.config import CircleReference
from sim.config import ArmConfig, Wall
from sim.errors import ShapeError
from sim.model import Model

# ---------------------------------------------------------------------------------------
# colours (RGB)
# ---------------------------------------------------------------------------------------
BACKGROUND_COLOR = (255, 255, 255)
#: fill of the forbidden side of a wall (normal . p - offset < 0)
FORBIDDEN_COLOR = (225, 225, 225)
HATCH_COLOR = (120, 120, 120)
WALL_COLOR = (40, 40, 40)
#: the controller's model of a wall, where it differs from the true one (a geometry mismatch)
MODEL_WALL_COLOR = (148, 103, 189)
CIRCLE_COLOR = (150, 150, 150)
ARM_COLOR = (31, 119, 180)
JOINT_COLOR = (20, 40, 70)
BASE_COLOR = (70, 70, 70)
TARGET_COLOR = (214, 39, 40)
DESIRED_COLOR = (44, 160, 44)
FORCE_COLOR = (255, 127, 14)
TEXT_COLOR = (0, 0, 0)
WARNING_COLOR = (200, 0, 0)

# ---------------------------------------------------------------------------------------
# sizes on the output image [px] (independent of the view's scale)
# ---------------------------------------------------------------------------------------
LINK_WIDTH_PX = 6
JOINT_RADIUS_PX = 5
END_EFFECTOR_RADIUS_PX = 4
BASE_HALF_WIDTH_PX = 9
WALL_WIDTH_PX = 2
MODEL_WALL_DASH_PX = 8
CIRCLE_WIDTH_PX = 1
HATCH_SPACING_PX = 10
HATCH_LENGTH_PX = 14
HATCH_WIDTH_PX = 1
TARGET_RADIUS_PX = 5
TARGET_WIDTH_PX = 2
DESIRED_HALF_SIZE_PX = 6
DESIRED_WIDTH_PX = 2
FORCE_WIDTH_PX = 3
FORCE_HEAD_LENGTH_PX = 10
FORCE_HEAD_HALF_WIDTH_PX = 5
CONE_WIDTH_PX = 1
TEXT_MARGIN_PX = 4
FONT_SIZE_PX = 12

# ---------------------------------------------------------------------------------------
# force arrows
# ---------------------------------------------------------------------------------------
#: arrow length per newton of contact force [m/N]: 0.05 m per 10 N
FORCE_SCALE_M_PER_N = 0.05 / 10.0
#: longest force arrow [m]
FORCE_ARROW_MAX_M = 0.15

# ---------------------------------------------------------------------------------------
# default view
# ---------------------------------------------------------------------------------------
#: margin added around the default view's content, as a fraction of its larger side
VIEW_MARGIN_FRACTION = 0.08
#: depth of the forbidden side kept in view behind a wall the arm can reach [m]
WALL_VIEW_DEPTH_M = 0.05
#: grid points per axis when bounding the region an intermediate joint can take
REACH_GRID_POINTS = 81
#: points sampled on the target circle when bounding that region
REACH_CIRCLE_POINTS = 90

NON_FINITE_MESSAGE = "non-finite state"


def _point_or_none(value, name: str) -> np.ndarray | None:
    """``value`` as a float (2,) point [m], ``None`` for ``None``; raise on a bad shape."""
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a point (x, y) in metres, got {value!r}.") from exc
    if arr.shape != (2,):
        raise ShapeError(
            f"{name} must have shape (2,), a point (x, y) in metres, got shape {arr.shape}."
        )
    return arr


def _chain_annulus(lengths: Sequence[float]) -> tuple[float, float]:
    """Inner and outer radius [m] of the positions a planar chain's tip can take."""
    total = float(sum(lengths))
    return max(0.0, 2.0 * max(lengths) - total), total


def _joint_region_box(lengths: Sequence[float], k: int, center: tuple[float, float],
                      radius: float) -> tuple[float, float, float, float] | None:
    """Bounding box (xmin, xmax, ymin, ymax) [m] of the positions joint ``k`` (0 < k < n) can
    take while the end effector is on the circle ``(center, radius)``, or ``None`` if none.

    Joint k must be reachable from the base by links 0..k-1 (an annulus about the origin)
    and reach some point of the circle with links k..n-1 (an annulus about that point). Both
    are tested on a grid, with a tolerance of one grid diagonal plus one circle chord.
    """
    a_in, a_out = _chain_annulus(lengths[:k])
    b_in, b_out = _chain_annulus(lengths[k:])
    cx, cy = center
    reach = radius + b_out
    x0, x1 = max(-a_out, cx - reach), min(a_out, cx + reach)
    y0, y1 = max(-a_out, cy - reach), min(a_out, cy + reach)
    if x0 > x1 or y0 > y1:
        return None
    xs = np.linspace(x0, x1, REACH_GRID_POINTS)
    ys = np.linspace(y0, y1, REACH_GRID_POINTS)
    gx, gy = (g.ravel() for g in np.meshgrid(xs, ys))
    angles = np.linspace(0.0, 2.0 * math.pi, REACH_CIRCLE_POINTS, endpoint=False)
    px = cx + radius * np.cos(angles)
    py = cy + radius * np.sin(angles)
    tol = (math.hypot(xs[1] - xs[0], ys[1] - ys[0])
           + 2.0 * radius * math.sin(math.pi / REACH_CIRCLE_POINTS))
    r_base = np.hypot(gx, gy)
    from_base = (r_base >= a_in - tol) & (r_base <= a_out + tol)
    r_tip = np.hypot(gx[:, None] - px[None, :], gy[:, None] - py[None, :])
    to_tip = np.any((r_tip >= b_in - tol) & (r_tip <= b_out + tol), axis=1)
    ok = from_base & to_tip
    if not ok.any():
        return None
    return float(gx[ok].min()), float(gx[ok].max()), float(gy[ok].min()), float(gy[ok].max())


def default_view(arm: ArmConfig, walls: Sequence[Wall], reference: CircleReference,
                 aspect: float = 1.0) -> tuple[float, float, float, float]:
    """A view box (xmin, xmax, ymin, ymax) [m] for an image of ``aspect`` = width / height.

    It contains the base, the target circle, every position the arm's joints can take while
    the end effector is on the circle, and, for each wall the arm can reach, the wall's point
    closest to the circle's centre with ``WALL_VIEW_DEPTH_M`` of its forbidden side; plus a
    margin of ``VIEW_MARGIN_FRACTION``, then widened to ``aspect`` (equal metres per pixel
    on both axes).
    """
    cx, cy = reference.center
    r = reference.radius
    boxes = [(0.0, 0.0, 0.0, 0.0), (cx - r, cx + r, cy - r, cy + r)]
    for k in range(1, arm.n):
        box = _joint_region_box(arm.lengths, k, reference.center, r)
        if box is not None:
            boxes.append(box)
    for wall in walls:
        nx, ny = wall.normal
        gap = wall.gap_of_point(reference.center)
        foot = np.array([cx - gap * nx, cy - gap * ny])
        if np.hypot(*foot) <= arm.reach:
            behind = foot - WALL_VIEW_DEPTH_M * np.array([nx, ny])
            for x, y in (foot, behind):
                boxes.append((float(x), float(x), float(y), float(y)))
    b = np.array(boxes)
    xmin, xmax, ymin, ymax = b[:, 0].min(), b[:, 1].max(), b[:, 2].min(), b[:, 3].max()
    margin = VIEW_MARGIN_FRACTION * max(xmax - xmin, ymax - ymin)
    return _fit_aspect((xmin - margin, xmax + margin, ymin - margin, ymax + margin), aspect)


def _fit_aspect(view, aspect: float) -> tuple[float, float, float, float]:
    """Widen the shorter side of ``view`` about its centre so that width / height = aspect."""
    xmin, xmax, ymin, ymax = view
    w, h = xmax - xmin, ymax - ymin
    if w < aspect * h:
        half = 0.5 * aspect * h
        mid = 0.5 * (xmin + xmax)
        xmin, xmax = mid - half, mid + half
    else:
        half = 0.5 * w / aspect
        mid = 0.5 * (ymin + ymax)
        ymin, ymax = mid - half, mid + half
    return float(xmin), float(xmax), float(ymin), float(ymax)


def _clip_line_to_box(point, direction, box) -> tuple[np.ndarray, np.ndarray] | None:
    """The segment of the line ``point + s direction`` inside ``box`` (xmin, xmax, ymin,
    ymax), as its two end points, or ``None`` if the line misses the box (Liang–Barsky)."""
    s_lo, s_hi = -math.inf, math.inf
    for axis, (lo, hi) in enumerate((box[0:2], box[2:4])):
        p, d = point[axis], direction[axis]
        if abs(d) < 1e-15:
            if p < lo or p > hi:
                return None
            continue
        s0, s1 = sorted(((lo - p) / d, (hi - p) / d))
        s_lo, s_hi = max(s_lo, s0), min(s_hi, s1)
    if s_lo > s_hi:
        return None
    return point + s_lo * direction, point + s_hi * direction


def _clip_polygon_to_half_plane(polygon, normal, offset) -> list[np.ndarray]:
    """Vertices of ``polygon`` (convex, a list of points) with ``normal . p - offset <= 0``
    (Sutherland–Hodgman against one edge)."""
    out = []
    n = np.asarray(normal)
    for i, a in enumerate(polygon):
        b = polygon[(i + 1) % len(polygon)]
        fa, fb = n @ a - offset, n @ b - offset
        if fa <= 0.0:
            out.append(a)
        if (fa < 0.0) != (fb < 0.0) and fa != fb:
            out.append(a + (fa / (fa - fb)) * (b - a))
    return out


class ArmRenderer:
    """Draws frames of a planar arm, its walls and its target circle with Pillow.

    Parameters
    ----------
    arm: the arm; its joint positions come from :meth:`sim.model.Model.joint_positions`.
    walls: the walls; wall i is admissible where ``normal . p - offset >= 0`` and its
        forbidden side is shaded and hatched.
    reference: the target circle X^nc, drawn as a thin full circle.
    width, height: image size [px], >= 16.
    view: (xmin, xmax, ymin, ymax) [m] to show; ``None`` uses :func:`default_view`. A
        view whose aspect differs from width / height is widened about its centre on its
        shorter side, so that a metre has the same length in pixels on both axes.
    supersample: draw at this integer factor and reduce with a box filter (anti-aliasing);
        1 (the default, fastest) draws the moving parts aliased on an anti-aliased
        background of factor :attr:`BACKGROUND_SUPERSAMPLE`.
    force_scale: force arrow length per newton [m/N].
    force_max: longest force arrow [m].

    Example
    -------
    >>> from sim import ArmConfig, Wall
    >>> from controllers import CircleReference
    >>> r = ArmRenderer(ArmConfig.two_link(), (Wall.floor(),), CircleReference())
    >>> r.render([0.9, -1.6], forces=[3.0], t=0.5, phase_name="FREE").shape
    (480, 480, 3)
    """

    #: factor at which the static background is drawn when ``supersample`` is 1
    BACKGROUND_SUPERSAMPLE = 2
    #: smallest image side [px]
    MIN_SIZE_PX = 16

    def __init__(self, arm: ArmConfig, walls: Sequence[Wall], reference: CircleReference, *,
                 width: int = 480, height: int = 480,
                 view: tuple[float, float, float, float] | None = None,
                 supersample: int = 1, force_scale: float = FORCE_SCALE_M_PER_N,
                 force_max: float = FORCE_ARROW_MAX_M):
        if not isinstance(arm, ArmConfig):
            raise TypeError(f"arm must be a sim.ArmConfig, got {type(arm).__name__}.")
        walls = tuple(walls)
        for i, w in enumerate(walls):
            if not isinstance(w, Wall):
                raise TypeError(f"walls[{i}] must be a sim.Wall, got {type(w).__name__}.")
        if not isinstance(reference, CircleReference):
            raise TypeError(f"reference must be a controllers.CircleReference, got "
                            f"{type(reference).__name__}.")
        for name, size in (("width", width), ("height", height)):
            if not (isinstance(size, (int, np.integer)) and size >= self.MIN_SIZE_PX):
                raise ValueError(f"{name} must be an integer >= {self.MIN_SIZE_PX} [px], got "
                                 f"{size!r}.")
        if not (isinstance(supersample, (int, np.integer)) and supersample >= 1):
            raise ValueError(f"supersample must be an integer >= 1, got {supersample!r}. "
                             f"Use 1 for speed, 2 or 3 for anti-aliasing.")
        for name, value in (("force_scale", force_scale), ("force_max", force_max)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}.")
        self.arm = arm
        self.walls = walls
        self.reference = reference
        self.width = int(width)
        self.height = int(height)
        self.supersample = int(supersample)
        self.force_scale = float(force_scale)
        self.force_max = float(force_max)
        self._model = Model(arm)
        self.model_walls: tuple[Wall, ...] = ()
        aspect = self.width / self.height
        if view is None:
            self.view = default_view(arm, walls, reference, aspect)
        else:
            self.view = _fit_aspect(self._check_view(view), aspect)
        #: length of one pixel [m]; the same on both axes
        self.metres_per_pixel = (self.view[1] - self.view[0]) / self.width
        self._background = self._draw_background()
        try:
            self._font = ImageFont.load_default(size=FONT_SIZE_PX)
        except (TypeError, ImportError, OSError):  # Pillow without FreeType: bitmap font
            self._font = ImageFont.load_default()

    def set_walls(self, walls: Sequence[Wall], model_walls: Sequence[Wall] | None = None):
        """Draw ``walls`` (the TRUE walls, hatched) from now on, and ``model_walls`` (the
        controller's model of them, dashed, in :data:`MODEL_WALL_COLOR`) where a model wall
        differs from the true one; ``None``: no model walls. The view is kept. Redraws the
        static background only when the walls change (an env calls this at every
        frame)."""
        walls = tuple(walls)
        model = tuple(model_walls) if model_walls is not None else ()
        for name, seq in (("walls", walls), ("model_walls", model)):
            for i, w in enumerate(seq):
                if not isinstance(w, Wall):
                    raise TypeError(f"{name}[{i}] must be a sim.Wall, got "
                                    f"{type(w).__name__}.")
        if model and len(model) != len(walls):
            raise ValueError(f"model_walls must have one wall per wall ({len(walls)}), got "
                             f"{len(model)}.")
        model = tuple(mw for mw, w in zip(model, walls) if mw != w)
        if walls == self.walls and model == self.model_walls:
            return
        self.walls, self.model_walls = walls, model
        self._background = self._draw_background()

    def __repr__(self) -> str:
        return (f"ArmRenderer(n={self.arm.n}, walls={len(self.walls)}, "
                f"{self.width}x{self.height}, view={self.view})")

    @staticmethod
    def _check_view(view) -> tuple[float, float, float, float]:
        try:
            xmin, xmax, ymin, ymax = (float(v) for v in view)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"view must be (xmin, xmax, ymin, ymax) in metres, got "
                             f"{view!r}.") from exc
        if not all(math.isfinite(v) for v in (xmin, xmax, ymin, ymax)):
            raise ValueError(f"view must be finite, got {view!r}.")
        if not (xmin < xmax and ymin < ymax):
            raise ValueError(f"view must have xmin < xmax and ymin < ymax, got {view!r}.")
        return xmin, xmax, ymin, ymax

    # -- view transform ---------------------------------------------------------------------
    def to_pixel(self, x: float, y: float) -> tuple[float, float]:
        """Continuous pixel coordinates (u, v) of the world point (x, y) [m]; the point lies
        in row ``int(v)``, column ``int(u)`` of a frame when ``0 <= u < width``,
        ``0 <= v < height``."""
        xmin, _, _, ymax = self.view
        return (x - xmin) / self.metres_per_pixel, (ymax - y) / self.metres_per_pixel

    def _px(self, points, scale: int) -> list[tuple[float, float]]:
        """World points (k, 2) [m] as pixel coordinates of an image ``scale`` times larger."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        u = (pts[:, 0] - self.view[0]) * (scale / self.metres_per_pixel)
        v = (self.view[3] - pts[:, 1]) * (scale / self.metres_per_pixel)
        return list(zip(u.tolist(), v.tolist()))

    # -- static layer ------------------------------------------------------------------------
    def _draw_background(self) -> dict[int, Image.Image]:
        """The walls, their forbidden sides and the target circle, at factor
        ``supersample`` (and at 1x, anti-aliased, when ``supersample`` is 1)."""
        scale = self.supersample if self.supersample > 1 else self.BACKGROUND_SUPERSAMPLE
        img = Image.new("RGB", (self.width * scale, self.height * scale), BACKGROUND_COLOR)
        draw = ImageDraw.Draw(img)
        xmin, xmax, ymin, ymax = self.view
        corners = [np.array(c) for c in ((xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax))]
        for wall in self.walls:
            forbidden = _clip_polygon_to_half_plane(corners, wall.normal, wall.offset)
            if len(forbidden) >= 3:
                draw.polygon(self._px(forbidden, scale), fill=FORBIDDEN_COLOR)
        for wall in self.walls:
            self._draw_wall(draw, wall, scale)
        for wall in self.model_walls:
            self._draw_model_wall(draw, wall, scale)
        cx, cy = self.reference.center
        (u, v), = self._px([(cx, cy)], scale)
        rad = self.reference.radius / self.metres_per_pixel * scale
        draw.ellipse((u - rad, v - rad, u + rad, v + rad), outline=CIRCLE_COLOR,
                     width=CIRCLE_WIDTH_PX * scale)
        layers = {scale: img}
        if self.supersample == 1:
            layers[1] = img.reduce(scale)
        return layers

    def _draw_wall(self, draw: ImageDraw.ImageDraw, wall: Wall, scale: int) -> None:
        """The wall line clipped to the view, with hatches on its forbidden side."""
        n = np.array(wall.normal)
        direction = np.array([-n[1], n[0]])
        segment = _clip_line_to_box(wall.offset * n, direction, self.view)
        if segment is None:
            return
        (ua, va), (ub, vb) = self._px(segment, scale)
        length = math.hypot(ub - ua, vb - va)
        if length > 0.0:
            # pixel axes: v points down, so a world vector (x, y) is (x, -y) in pixels
            tangent = np.array([ub - ua, vb - va]) / length
            inward = np.array([-n[0], n[1]])  # towards the forbidden side
            hatch = (inward + tangent) / math.sqrt(2.0) * (HATCH_LENGTH_PX * scale)
            spacing = HATCH_SPACING_PX * scale
            # start one hatch length before the segment so its first end is covered too
            for s in np.arange(-HATCH_LENGTH_PX * scale, length + spacing, spacing):
                a = np.array([ua, va]) + s * tangent
                b = a + hatch
                draw.line([tuple(a), tuple(b)], fill=HATCH_COLOR, width=HATCH_WIDTH_PX * scale)
        draw.line([(ua, va), (ub, vb)], fill=WALL_COLOR, width=WALL_WIDTH_PX * scale)

    def _draw_model_wall(self, draw: ImageDraw.ImageDraw, wall: Wall, scale: int) -> None:
        """The controller's model of a wall: a dashed line, no hatches."""
        n = np.array(wall.normal)
        segment = _clip_line_to_box(wall.offset * n, np.array([-n[1], n[0]]), self.view)
        if segment is None:
            return
        (ua, va), (ub, vb) = self._px(segment, scale)
        length = math.hypot(ub - ua, vb - va)
        if length <= 0.0:
            return
        tangent = np.array([ub - ua, vb - va]) / length
        dash = MODEL_WALL_DASH_PX * scale
        for s0 in np.arange(0.0, length, 2 * dash):
            a = np.array([ua, va]) + s0 * tangent
            b = np.array([ua, va]) + min(s0 + dash, length) * tangent
            draw.line([tuple(a), tuple(b)], fill=MODEL_WALL_COLOR,
                      width=WALL_WIDTH_PX * scale)

    # -- a frame -----------------------------------------------------------------------------
    def _check_theta(self, theta) -> np.ndarray:
        try:
            arr = np.asarray(theta, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"theta must be an array of {self.arm.n} joint angles [rad], got "
                             f"{theta!r}.") from exc
        if arr.shape != (self.arm.n,):
            raise ShapeError(f"theta must have shape ({self.arm.n},), one joint angle [rad] "
                             f"per link, got shape {arr.shape}.")
        return arr

    def _check_forces(self, forces, name: str = "forces",
                      what: str = "contact force [N]") -> np.ndarray | None:
        if forces is None:
            return None
        m = len(self.walls)
        try:
            arr = np.asarray(forces, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} must be an array of {m} values, one {what} per "
                             f"wall, got {forces!r}.") from exc
        if arr.shape != (m,):
            raise ShapeError(f"{name} must have shape ({m},), one {what} per wall, "
                             f"got shape {arr.shape}.")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite, got {arr.tolist()}.")
        return arr

    def render(self, theta, *, target_point=None, desired_point=None, forces=None,
               tangential_forces=None, mu=None, phase_name: str | Enum | None = None,
               t: float | None = None) -> np.ndarray:
        """One frame, an (height, width, 3) uint8 RGB array.

        theta: (n,) joint angles [rad]. If any entry is not finite, the arm and the force
            arrows are left out and the frame says "non-finite state".
        target_point: (2,) the current reference point X^nc(t) [m], a red ring.
        desired_point: (2,) the desired point [m], a green square. Non-finite points are
            left out.
        forces: (m,) contact force of each wall [N] (>= 0; non-positive entries draw no
            arrow); an arrow from the end effector along the wall's normal, ``force_scale``
            metres per newton, at most ``force_max`` metres.
        tangential_forces: (m,) tangential force of each wall [N] along its tangent
            t = (-n_y, n_x) (None: 0). The arrow then draws the resultant λ_n n + λ_t t.
        mu: (m,) Coulomb coefficient of each wall (None: the walls' own ``mu``). Where
            μ > 0 and the wall carries a force, the two edges of its friction cone
            {|λ_t| <= μ λ_n} are drawn from the end effector, so the arrow is seen inside
            the cone (sticking) or on an edge (sliding).
        phase_name: the controller phase (a string, or an enum member: its name), written
            in the top-left corner.
        t: time [s], written in the top-left corner.

        Raises ValueError (a :class:`sim.errors.ShapeError` for a wrong shape) on bad input.
        """
        theta = self._check_theta(theta)
        target = _point_or_none(target_point, "target_point")
        desired = _point_or_none(desired_point, "desired_point")
        forces = self._check_forces(forces)
        tangential = self._check_forces(tangential_forces, "tangential_forces",
                                        "tangential force [N]")
        mu = self._check_forces(mu, "mu", "Coulomb coefficient")
        if mu is not None and np.any(mu < 0.0):
            raise ValueError(f"mu must be >= 0 on every wall, got {mu.tolist()}.")
        if t is not None:
            try:
                t = float(t)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"t must be a time in seconds, got {t!r}.") from exc
        finite = bool(np.all(np.isfinite(theta)))

        scale = self.supersample
        img = self._background[scale].copy()
        draw = ImageDraw.Draw(img)
        if finite:
            joints = self._model.joint_positions(theta)
            n = len(joints) - 1
            # each wall's contact point: the tip, or another point of the arm (issue 32)
            points = [joints[-1] if w.points[0].is_tip(n) else
                      self._model.point(theta, w.points[0].link, w.points[0].s)
                      for w in self.walls]
            if forces is not None:
                self._draw_forces(draw, points, forces, scale, tangential, mu)
            self._draw_arm(draw, joints, scale)
            if forces is not None:
                self._draw_contact_points(draw, points, forces, scale, n)
        if target is not None and np.all(np.isfinite(target)):
            (u, v), = self._px(target, scale)
            rad = TARGET_RADIUS_PX * scale
            draw.ellipse((u - rad, v - rad, u + rad, v + rad), outline=TARGET_COLOR,
                         width=TARGET_WIDTH_PX * scale)
        if desired is not None and np.all(np.isfinite(desired)):
            (u, v), = self._px(desired, scale)
            half = DESIRED_HALF_SIZE_PX * scale
            draw.rectangle((u - half, v - half, u + half, v + half), outline=DESIRED_COLOR,
                           width=DESIRED_WIDTH_PX * scale)
        if scale > 1:
            img = img.reduce(scale)
        self._draw_text(img, t, phase_name, finite)
        return np.array(img, dtype=np.uint8)

    def _draw_arm(self, draw: ImageDraw.ImageDraw, joints: np.ndarray, scale: int) -> None:
        """Base, links, joints and end effector; ``joints`` (n + 1, 2) [m]."""
        pts = self._px(joints, scale)
        u0, v0 = pts[0]
        half = BASE_HALF_WIDTH_PX * scale
        draw.polygon([(u0 - half, v0 + half), (u0 + half, v0 + half), (u0, v0)],
                     fill=BASE_COLOR)
        draw.line(pts, fill=ARM_COLOR, width=LINK_WIDTH_PX * scale, joint="curve")
        rad = JOINT_RADIUS_PX * scale
        for u, v in pts[:-1]:
            draw.ellipse((u - rad, v - rad, u + rad, v + rad), fill=JOINT_COLOR)
        u, v = pts[-1]
        rad = END_EFFECTOR_RADIUS_PX * scale
        draw.ellipse((u - rad, v - rad, u + rad, v + rad), fill=ARM_COLOR)

    def _draw_contact_points(self, draw: ImageDraw.ImageDraw, points, forces: np.ndarray,
                             scale: int, n: int) -> None:
        """A ring in the force colour at each loaded contact point that is not the end
        effector (the elbow on a floor, issue 32): where the arm touches the wall."""
        rad = END_EFFECTOR_RADIUS_PX * scale
        for wall, p, force in zip(self.walls, points, forces):
            if not force > 0.0 or wall.points[0].is_tip(n):
                continue
            (u, v), = self._px(p, scale)
            draw.ellipse((u - rad, v - rad, u + rad, v + rad), outline=FORCE_COLOR,
                         width=CONE_WIDTH_PX * scale + scale)

    def _draw_forces(self, draw: ImageDraw.ImageDraw, points, forces: np.ndarray,
                     scale: int, tangential: np.ndarray | None = None,
                     mu: np.ndarray | None = None) -> None:
        """An arrow from each loaded wall's contact point (``points[i]``, (2,) [m]: the end
        effector, or another point of the arm) for each loaded wall: the contact force
        λ_n n + λ_t t (along the normal n without friction), inside the friction cone's two
        edges when the wall's μ > 0."""
        for i, (wall, force) in enumerate(zip(self.walls, forces)):
            if not force > 0.0:
                continue
            (u0, v0), = self._px(points[i], scale)
            n_xy = np.array(wall.normal)
            t_xy = np.array([-n_xy[1], n_xy[0]])
            mu_i = wall.mu if mu is None else float(mu[i])
            lam_t = 0.0 if tangential is None else float(tangential[i])
            if mu_i > 0.0:
                edge_px = scale * self.force_max / self.metres_per_pixel
                for sign in (1.0, -1.0):
                    e = (n_xy + sign * mu_i * t_xy) / math.hypot(1.0, mu_i)
                    draw.line([(u0, v0), (u0 + edge_px * e[0], v0 - edge_px * e[1])],
                              fill=FORCE_COLOR, width=CONE_WIDTH_PX * scale)
            f_xy = force * n_xy + lam_t * t_xy
            magnitude = math.hypot(f_xy[0], f_xy[1])
            length_px = min(magnitude * self.force_scale, self.force_max) / self.metres_per_pixel
            length_px *= scale
            d = np.array([f_xy[0], -f_xy[1]]) / magnitude  # pixel axes, v down
            side = np.array([-d[1], d[0]])
            head = FORCE_HEAD_LENGTH_PX * scale
            end = np.array([u0, v0]) + max(length_px, head) * d
            neck = end - head * d
            if length_px > head:
                draw.line([(u0, v0), tuple(neck)], fill=FORCE_COLOR,
                          width=FORCE_WIDTH_PX * scale)
            wing = FORCE_HEAD_HALF_WIDTH_PX * scale * side
            draw.polygon([tuple(end), tuple(neck + wing), tuple(neck - wing)], fill=FORCE_COLOR)

    def _draw_text(self, img: Image.Image, t: float | None, phase_name: str | Enum | None,
                   finite: bool) -> None:
        """The time and phase line, and the non-finite warning, at the output size."""
        parts = []
        if t is not None:
            parts.append(f"t = {t:.3f} s")
        if phase_name is not None:
            name = phase_name.name if isinstance(phase_name, Enum) else str(phase_name)
            parts.append(f"phase: {name}")
        if not parts and finite:
            return
        draw = ImageDraw.Draw(img)
        x = y = TEXT_MARGIN_PX
        if parts:
            draw.text((x, y), "   ".join(parts), fill=TEXT_COLOR, font=self._font)
            y += FONT_SIZE_PX + TEXT_MARGIN_PX
        if not finite:
            draw.text((x, y), NON_FINITE_MESSAGE, fill=WARNING_COLOR, font=self._font)


class HumanWindow:
    """Shows frames in a matplotlib window, for ``render_mode="human"``.

    ``matplotlib.pyplot`` is imported on the first :meth:`show`, never at import time, so a
    headless machine can import this module (there, matplotlib's non-interactive backend
    makes :meth:`show` a no-op apart from a warning).

    fps: frames per second the window is paced at (``plt.pause(1 / fps)``) [1/s], > 0.
    title: window title.
    """

    def __init__(self, fps: float = 30.0, title: str = "complementarity-gym"):
        if not (math.isfinite(fps) and fps > 0.0):
            raise ValueError(f"fps must be a finite number > 0, got {fps!r}.")
        self.fps = float(fps)
        self.title = title
        self._fig = None
        self._image = None

    def show(self, frame: np.ndarray) -> None:
        """Display ``frame``, an (height, width, 3) uint8 RGB array, and pause 1 / fps s."""
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise ShapeError(f"frame must have shape (height, width, 3), got {frame.shape}.")
        import matplotlib.pyplot as plt

        if self._fig is None or not plt.fignum_exists(self._fig.number):
            self._fig, ax = plt.subplots(num=self.title)
            ax.set_axis_off()
            self._image = ax.imshow(frame)
            self._fig.tight_layout(pad=0)
        else:
            self._image.set_data(frame)
        plt.pause(1.0 / self.fps)

    def close(self) -> None:
        """Close the window (if open)."""
        if self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            self._fig = None
            self._image = None
