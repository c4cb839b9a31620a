"""The Pillow renderer of :mod:`envs.rendering`: frame format, what is drawn where, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import CircleReference
from envs.rendering import (
    ARM_COLOR,
    BACKGROUND_COLOR,
    FORCE_COLOR,
    ArmRenderer,
    HumanWindow,
    default_view,
)
from sim import ArmConfig, Model, Wall

REFERENCE = CircleReference(center=(0.65, 0.0), radius=0.1)

#: (arm, walls, a state whose end effector is above the floor and left of every wall)
SETUPS = {
    "two_link_floor": (ArmConfig.two_link(), (Wall.floor(e=0.7),), (0.9, -1.6)),
    "three_link_floor_wall": (ArmConfig.three_link(), (Wall.floor(), Wall.x_max(0.7)),
                              (0.9, -1.2, -0.6)),
}

#: a clear patch next to the floor: this far from the left edge of the view [m] ...
PATCH_X_FROM_LEFT_M = 0.03
#: ... and this far above / below the floor line [m]
PATCH_DEPTH_M = 0.015
#: half side of that patch [px]
PATCH_HALF_PX = 3
#: the top-left corner where the renderer writes its text [px]
TEXT_ROWS_PX, TEXT_COLUMNS_PX = 40, 120
#: a pixel of red text has its red channel above its green one by more than this
RED_MARGIN = 60


@pytest.fixture(params=sorted(SETUPS))
def setup(request):
    arm, walls, theta = SETUPS[request.param]
    return ArmRenderer(arm, walls, REFERENCE), np.array(theta)


def _pixel(renderer: ArmRenderer, x: float, y: float) -> tuple[int, int]:
    """(row, column) of the world point (x, y) [m]."""
    u, v = renderer.to_pixel(x, y)
    return int(math.floor(v)), int(math.floor(u))


def _patch(frame: np.ndarray, row: int, col: int) -> np.ndarray:
    h = PATCH_HALF_PX
    return frame[row - h:row + h + 1, col - h:col + h + 1].reshape(-1, 3)


def _count(frame: np.ndarray, color) -> int:
    return int(np.all(frame == np.array(color, dtype=np.uint8), axis=-1).sum())


def test_shape_and_dtype(setup):
    renderer, theta = setup
    frame = renderer.render(theta)
    assert frame.shape == (480, 480, 3)
    assert frame.dtype == np.uint8


def test_custom_size_and_view_keep_equal_aspect():
    arm, walls, theta = SETUPS["two_link_floor"]
    renderer = ArmRenderer(arm, walls, REFERENCE, width=320, height=240,
                           view=(-0.2, 0.9, -0.3, 0.6))
    assert renderer.render(theta).shape == (240, 320, 3)
    xmin, xmax, ymin, ymax = renderer.view
    assert xmin <= -0.2 and xmax >= 0.9 and ymin <= -0.3 and ymax >= 0.6
    assert (xmax - xmin) / 320 == pytest.approx((ymax - ymin) / 240)


def test_default_view_contains_circle_base_and_walls(setup):
    renderer, _ = setup
    xmin, xmax, ymin, ymax = renderer.view
    cx, cy = REFERENCE.center
    r = REFERENCE.radius
    assert xmin < 0.0 < xmax and ymin < 0.0 < ymax
    assert xmin < cx - r and cx + r < xmax and ymin < cy - r and cy + r < ymax
    for wall in renderer.walls:  # the wall's point nearest the circle centre is in view
        gap = wall.gap_of_point(REFERENCE.center)
        fx, fy = cx - gap * wall.normal[0], cy - gap * wall.normal[1]
        assert xmin < fx < xmax and ymin < fy < ymax
    assert (xmax - xmin) / renderer.width == pytest.approx((ymax - ymin) / renderer.height)
    assert renderer.view == default_view(renderer.arm, renderer.walls, REFERENCE)


def test_frame_is_not_blank(setup):
    renderer, theta = setup
    frame = renderer.render(theta)
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 3
    assert _count(frame, BACKGROUND_COLOR) > 0.2 * frame.shape[0] * frame.shape[1]


def test_arm_colour_at_end_effector(setup):
    renderer, theta = setup
    frame = renderer.render(theta)
    x, y = Model(renderer.arm).fk(theta)
    row, col = _pixel(renderer, x, y)
    assert tuple(frame[row, col]) == ARM_COLOR
    # and the arm moves with theta: another state leaves that pixel
    other = renderer.render(theta + 0.3)
    assert tuple(other[row, col]) != ARM_COLOR


def test_floor_forbidden_side_is_shaded_admissible_side_is_background(setup):
    renderer, theta = setup
    frame = renderer.render(theta)
    x = renderer.view[0] + PATCH_X_FROM_LEFT_M
    above = _patch(frame, *_pixel(renderer, x, PATCH_DEPTH_M))
    below = _patch(frame, *_pixel(renderer, x, -PATCH_DEPTH_M))
    assert np.all(above == BACKGROUND_COLOR)
    assert not np.any(np.all(below == BACKGROUND_COLOR, axis=-1))
    # hatched: the strip under the floor has more than one shade
    row0, _ = _pixel(renderer, x, 0.0)
    strip = frame[row0 + 2:row0 + 10, : renderer.width // 10].reshape(-1, 3)
    assert len(np.unique(strip, axis=0)) > 1


def test_force_arrow_only_when_force_is_positive(setup):
    renderer, theta = setup
    m = len(renderer.walls)
    assert _count(renderer.render(theta), FORCE_COLOR) == 0
    assert _count(renderer.render(theta, forces=np.zeros(m)), FORCE_COLOR) == 0
    assert _count(renderer.render(theta, forces=-np.ones(m)), FORCE_COLOR) == 0
    small = _count(renderer.render(theta, forces=np.full(m, 5.0)), FORCE_COLOR)
    large = _count(renderer.render(theta, forces=np.full(m, 20.0)), FORCE_COLOR)
    assert 0 < small < large
    # the floor's arrow points up (+y) from the end effector
    forces = np.zeros(m)
    forces[0] = 20.0
    frame = renderer.render(theta, forces=forces)
    x, y = Model(renderer.arm).fk(theta)
    rows, _ = np.nonzero(np.all(frame == FORCE_COLOR, axis=-1))
    ee_row, _ = _pixel(renderer, x, y)
    assert rows.max() <= ee_row and rows.min() < ee_row - 10


def test_markers_and_text_change_the_frame(setup):
    renderer, theta = setup
    plain = renderer.render(theta)
    with_target = renderer.render(theta, target_point=REFERENCE.point(2.0))
    with_desired = renderer.render(theta, desired_point=REFERENCE.point(2.0))
    with_text = renderer.render(theta, t=1.25, phase_name="FREE")
    assert not np.array_equal(plain, with_target)
    assert not np.array_equal(plain, with_desired)
    assert not np.array_equal(with_target, with_desired)
    assert not np.array_equal(plain, with_text)


def test_deterministic(setup):
    renderer, theta = setup
    kwargs = dict(target_point=REFERENCE.point(0.3), desired_point=REFERENCE.point(0.4),
                  forces=np.full(len(renderer.walls), 7.0), t=0.3, phase_name="FREE")
    first = renderer.render(theta, **kwargs)
    second = renderer.render(theta, **kwargs)
    fresh = ArmRenderer(renderer.arm, renderer.walls, REFERENCE).render(theta, **kwargs)
    assert np.array_equal(first, second)
    assert np.array_equal(first, fresh)


@pytest.mark.parametrize("supersample", [2, 3])
def test_supersampled_frame_has_the_same_format(supersample):
    arm, walls, theta = SETUPS["two_link_floor"]
    renderer = ArmRenderer(arm, walls, REFERENCE, supersample=supersample)
    frame = renderer.render(theta, forces=[10.0], t=0.0)
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8
    row, col = _pixel(renderer, *Model(arm).fk(theta))
    assert tuple(frame[row, col]) == ARM_COLOR


def test_bad_theta_shape_raises(setup):
    renderer, theta = setup
    n = renderer.arm.n
    expected = rf"theta must have shape \({n},\).*got shape \({n + 1},\)"
    with pytest.raises(ValueError, match=expected):
        renderer.render(np.zeros(n + 1))
    with pytest.raises(ValueError, match=r"theta must have shape"):
        renderer.render(np.zeros((n, 1)))
    with pytest.raises(ValueError, match=r"theta must be an array"):
        renderer.render(["a"] * n)


def test_bad_optional_inputs_raise(setup):
    renderer, theta = setup
    m = len(renderer.walls)
    with pytest.raises(ValueError, match=rf"forces must have shape \({m},\)"):
        renderer.render(theta, forces=np.ones(m + 1))
    with pytest.raises(ValueError, match=r"forces must be finite"):
        renderer.render(theta, forces=np.full(m, np.nan))
    with pytest.raises(ValueError, match=r"target_point must have shape \(2,\)"):
        renderer.render(theta, target_point=(0.1, 0.2, 0.3))
    with pytest.raises(ValueError, match=r"desired_point must have shape \(2,\)"):
        renderer.render(theta, desired_point=0.1)
    with pytest.raises(ValueError, match=r"t must be a time"):
        renderer.render(theta, t="soon")


def test_bad_constructor_arguments_raise():
    arm, walls, _ = SETUPS["two_link_floor"]
    with pytest.raises(ValueError, match=r"view must have xmin < xmax"):
        ArmRenderer(arm, walls, REFERENCE, view=(1.0, 0.0, -1.0, 1.0))
    with pytest.raises(ValueError, match=r"width must be an integer"):
        ArmRenderer(arm, walls, REFERENCE, width=0)
    with pytest.raises(ValueError, match=r"supersample must be an integer >= 1"):
        ArmRenderer(arm, walls, REFERENCE, supersample=0)
    with pytest.raises(TypeError, match=r"walls\[0\] must be a sim.Wall"):
        ArmRenderer(arm, ("floor",), REFERENCE)
    with pytest.raises(TypeError):
        ArmRenderer(arm, walls, REFERENCE, colour="red")  # unknown keyword


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_theta_draws_no_arm_and_says_so(setup, bad):
    renderer, theta = setup
    theta = theta.copy()
    theta[-1] = bad
    frame = renderer.render(theta, forces=np.full(len(renderer.walls), 10.0),
                            target_point=REFERENCE.point(1.0))
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8
    assert _count(frame, ARM_COLOR) == 0
    assert _count(frame, FORCE_COLOR) == 0
    # "non-finite state" is written in red in the top-left corner, where a finite state's
    # frame is background
    corner = (slice(0, TEXT_ROWS_PX), slice(0, TEXT_COLUMNS_PX))
    assert np.all(renderer.render(np.zeros(renderer.arm.n))[corner] == BACKGROUND_COLOR)
    red = frame[corner].astype(int)
    assert np.any(red[..., 0] - red[..., 1] > RED_MARGIN)


def test_human_window_shows_frames_headless(setup):
    import warnings

    import matplotlib.pyplot as plt

    renderer, theta = setup
    backend = plt.get_backend()
    plt.switch_backend("Agg")
    try:
        window = HumanWindow(fps=1000.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # Agg: "non-interactive" warnings
            window.show(renderer.render(theta))
            window.show(renderer.render(theta + 0.1))
        assert window._image.get_array().shape == (480, 480, 3)
        window.close()
        with pytest.raises(ValueError, match=r"frame must have shape"):
            window.show(np.zeros((4, 4)))
    finally:
        plt.switch_backend(backend)


def test_a_loaded_contact_point_off_the_tip_is_ringed_and_its_arrow_starts_there():
    """Issue 32: with the tip and the elbow on the floor (the last link flat), a force on
    the elbow's wall draws a ring and an arrow at the elbow, in the force colour; no force
    there draws nothing at the elbow. The tip's wall draws from the tip, as before."""
    from controllers.scenarios import SCENARIOS

    sc = SCENARIOS["floor_elbow"]
    renderer = ArmRenderer(sc.arm, sc.walls, sc.reference)
    theta = np.array([-1.0, 0.75, 0.25])      # phi = 0: elbow and tip at the same height
    elbow = Model(sc.arm).point(theta, -2, 1.0)
    tip = Model(sc.arm).fk(theta)
    r = 6  # px around a point

    def near(frame, p):
        row, col = _pixel(renderer, *p)
        return _count(frame[row - r:row + r + 1, col - r:col + r + 1], FORCE_COLOR)

    none = renderer.render(theta, forces=np.zeros(2))
    elbow_only = renderer.render(theta, forces=np.array([0.0, 5.0]))
    tip_only = renderer.render(theta, forces=np.array([5.0, 0.0]))
    assert near(none, elbow) == 0 and near(none, tip) == 0
    assert near(elbow_only, elbow) > 20 and near(elbow_only, tip) == 0
    assert near(tip_only, tip) > 0 and near(tip_only, elbow) == 0
