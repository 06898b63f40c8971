"""Pinhole camera: hand-computed projections, visibility, Jacobian, validation."""

import numpy as np
import pytest

from armtrack.errors import InputError
from armtrack.sensing import (
    PinholeCamera,
    look_at,
    pixel_rays,
    project,
    project_jacobian,
    project_visible,
    projection_matrix,
    stereo_rig,
    to_camera,
    visibility,
)


def test_defaults_are_seed000_ar0330():
    cam = PinholeCamera()
    assert cam.focal_length == 8e-3
    assert cam.pixel_pitch == (2.2e-6, 2.2e-6)
    assert cam.resolution == (2048, 1536)
    assert cam.principal_point == (1023.5, 767.5)
    assert cam.fx == pytest.approx(8e-3 / 2.2e-6, rel=1e-15)


def test_projection_by_hand_identity_pose():
    # camera at the base origin, looking along base z: X_cam = X_base
    cam = PinholeCamera(focal_length=0.01, pixel_pitch=(5e-6, 4e-6), resolution=(640, 480),
                        principal_point=(320.0, 240.0))
    X = np.array([[0.1, -0.05, 2.0], [0.0, 0.0, 1.0]])
    fx, fy = 0.01 / 5e-6, 0.01 / 4e-6  # 2000 px, 2500 px
    expect = np.array([[fx * 0.1 / 2.0 + 320.0, fy * -0.05 / 2.0 + 240.0], [320.0, 240.0]])
    np.testing.assert_allclose(project(cam, X), expect, rtol=0, atol=1e-12)


def test_projection_by_hand_rotated_pose():
    # camera 2 m in front of the base origin on +x, looking back along -x, image up = +z
    pose = look_at([2.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    R = pose[:3, :3]
    np.testing.assert_allclose(R[:, 2], [-1, 0, 0], atol=1e-15)  # z forward
    np.testing.assert_allclose(R[:, 0], [0, 1, 0], atol=1e-15)  # x right = base +y
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-15)  # y down = base -z
    cam = PinholeCamera(pose=pose)
    f = 8e-3 / 2.2e-6
    # base point (0.5, 0.2, 0.1): depth 1.5, right 0.2, down -0.1
    u = f * 0.2 / 1.5 + 1023.5
    v = f * -0.1 / 1.5 + 767.5
    np.testing.assert_allclose(project(cam, [0.5, 0.2, 0.1]), [u, v], atol=1e-10)
    np.testing.assert_allclose(to_camera(cam, [0.5, 0.2, 0.1]), [0.2, -0.1, 1.5], atol=1e-15)


def test_projection_matrix_agrees():
    rig = stereo_rig()
    rng = np.random.default_rng(0)
    X = np.array([0.45, 0, 0.3]) + rng.uniform(-0.2, 0.2, (50, 3))
    for cam in rig.cameras:
        P = projection_matrix(cam)
        xh = np.c_[X, np.ones(50)] @ P.T
        np.testing.assert_allclose(xh[:, :2] / xh[:, 2:], project(cam, X), atol=1e-9)


def test_batched_shapes_and_equal_loop():
    cam = stereo_rig().left
    rng = np.random.default_rng(1)
    X = np.array([0.45, 0, 0.3]) + rng.uniform(-0.2, 0.2, (4, 5, 3))
    uv = project(cam, X)
    assert uv.shape == (4, 5, 2)
    loop = np.array([[project(cam, X[i, j]) for j in range(5)] for i in range(4)])
    # Another code path (batched vs single point): last bits may differ by CPU.
    # Pixel coordinates are ~1e3 px; 1e-9 px is far below any quantisation.
    np.testing.assert_allclose(uv, loop, rtol=0, atol=1e-9)
    assert visibility(cam, X).shape == (4, 5)
    assert project_jacobian(cam, X).shape == (4, 5, 2, 3)


def test_visibility_front_and_image_bounds():
    cam = PinholeCamera(focal_length=1e-2, pixel_pitch=1e-5, resolution=(100, 80))  # f = 1000 px, c = (49.5, 39.5)
    # pixel u = 1000 x/z + 49.5; right edge u = 99.5  -> x/z = 0.05
    X = np.array([
        [0.0, 0.0, 1.0],  # centre
        [0.0, 0.0, -1.0],  # behind
        [0.0499, 0.0, 1.0],  # just inside right edge
        [0.0501, 0.0, 1.0],  # just outside
        [-0.0499, -0.0399, 1.0],  # inside top-left corner
        [0.0, 0.0401, 1.0],  # below the bottom edge
    ])
    uv, vis = project_visible(cam, X)
    np.testing.assert_array_equal(vis, [True, False, True, False, True, False])
    assert np.all(np.isnan(uv[1]))
    np.testing.assert_array_equal(visibility(cam, X), vis)


def test_jacobian_matches_central_differences():
    cam = stereo_rig().right
    X = np.array([[0.4, 0.1, 0.25], [0.6, -0.2, 0.4]])
    J = project_jacobian(cam, X)
    h = 1e-6
    Jfd = np.stack([(project(cam, X + h * e) - project(cam, X - h * e)) / (2 * h) for e in np.eye(3)], -1)
    np.testing.assert_allclose(J, Jfd, rtol=1e-7, atol=1e-6)


def test_pixel_rays_point_at_the_point():
    cam = stereo_rig().left
    X = np.array([[0.4, 0.1, 0.25], [0.6, -0.2, 0.4]])
    d = pixel_rays(cam, project(cam, X))
    expect = (X - cam.center) / np.linalg.norm(X - cam.center, axis=1, keepdims=True)
    np.testing.assert_allclose(d, expect, atol=1e-12)


@pytest.mark.parametrize(
    "kw",
    [
        {"focal_length": 0.0},
        {"focal_length": -1.0},
        {"pixel_pitch": 0.0},
        {"resolution": (0, 10)},
        {"resolution": (10.5, 10)},
        {"principal_point": (1.0, np.nan)},
        {"pose": np.eye(3)},
        {"pose": np.diag([1.0, 1.0, -1.0, 1.0])},  # reflection
        {"pose": np.full((4, 4), np.nan)},
    ],
)
def test_invalid_camera_is_a_clear_error(kw):
    with pytest.raises(InputError):
        PinholeCamera(**kw)


def test_look_at_rejects_degenerate():
    with pytest.raises(InputError, match="coincide"):
        look_at([0, 0, 0], [0, 0, 0])
    with pytest.raises(InputError, match="parallel"):
        look_at([0, 0, 0], [0, 0, 1])


def test_camera_is_immutable():
    cam = PinholeCamera()
    with pytest.raises(Exception):
        cam.focal_length = 1.0
    with pytest.raises(ValueError):
        cam.pose[0, 0] = 2.0
