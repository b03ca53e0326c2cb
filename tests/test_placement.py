import numpy as np
import pytest

from addon.core import kinematics, rotations
from addon.core.hand_model import default_hand_model
from addon.inference.placement import camera_matrix, focal_from_fov, place_wrist


def posed_hand_in_view(frames, rng):
    """Camera-space joints (metres) of the rest hand turned and placed 0.3-0.6 m in front of the camera."""
    rest = default_hand_model().rest_joints()
    turn = rotations.normalize(rng.normal(size=(frames, 4)))
    joints = rotations.rotate(turn[:, None], rest[None] - rest[0])
    wrist = np.stack(
        (rng.uniform(-0.1, 0.1, frames), rng.uniform(-0.08, 0.08, frames), rng.uniform(0.3, 0.6, frames)), 1
    )
    return joints + wrist[:, None], wrist, kinematics.reference_length(rest)


def project(joints, camera):
    pixels = joints @ camera.T
    return pixels[..., :2] / pixels[..., 2:]


def test_recovers_the_wrist_of_a_projected_hand():
    rng = np.random.default_rng(0)
    image_size = (1280, 720)
    focal = focal_from_fov(image_size)
    camera = camera_matrix(image_size, focal)
    joints, wrist, length = posed_hand_in_view(8, rng)
    uv = project(joints, camera)
    xyz = kinematics.normalize_joints(joints)  # what DetNet would say
    assert np.allclose(place_wrist(uv, xyz, length, image_size, focal), wrist, atol=1e-9)
    # Zero-confidence joints (here: wrong pixels) do not pull the solution.
    confidence = np.ones((8, 21))
    confidence[:, 4], uv[:, 4] = 0.0, 0.0
    assert np.allclose(place_wrist(uv, xyz, length, image_size, focal, confidence), wrist, atol=2e-4)


def test_focal_from_field_of_view():
    assert focal_from_fov((1000, 500), 90.0) == pytest.approx(500.0)
    assert focal_from_fov((640, 480)) == pytest.approx(320 / np.tan(np.radians(30)))
    camera = camera_matrix((640, 480), 500.0)
    assert np.allclose(camera, [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]])
