import numpy as np
import pytest

from addon.core import kinematics, rotations
from addon.core.hand_model import HandModel, HandModelError, default_hand_model
from addon.core.skeleton import ARTICULATED_JOINTS, TIP_JOINTS


@pytest.fixture(scope="module")
def model():
    return default_hand_model()


def test_bundled_model_layout(model):
    assert model.hand == "right"
    assert len(model.vertices) >= 1000
    assert model.joint_template.shape == (21, 3)
    assert model.num_betas == 10
    assert model.skin_weights.shape == (len(model.vertices), 16)
    assert np.allclose(model.skin_weights.sum(axis=1), 1.0, atol=1e-5)
    assert np.all(model.skin_weights >= 0)
    assert model.faces.min() >= 0 and model.faces.max() < len(model.vertices)
    # Tips are the fingertip vertices.
    assert np.allclose(model.joint_template[list(TIP_JOINTS)], model.vertices[model.fingertip_vertex_ids])


def test_bundled_model_is_an_adult_hand_in_its_rest_frame(model):
    length = kinematics.reference_length(model.joint_template)
    assert 0.08 <= length <= 0.11
    origin, axes = kinematics.hand_frame(model.joint_template)
    assert np.allclose(origin, 0.0, atol=1e-6)
    assert np.allclose(axes, np.eye(3), atol=1e-5)


def test_every_articulated_joint_moves_some_vertices(model):
    dominant = np.argmax(model.skin_weights, axis=1)
    assert set(dominant.tolist()) == set(range(len(ARTICULATED_JOINTS)))


def test_rest_pose_fk_reproduces_rest_joints_and_mesh(model):
    identity = rotations.identity_quat((21,))
    vertices, joints = model.pose(identity)
    assert np.allclose(joints, model.joint_template, atol=1e-7)
    assert np.allclose(vertices, model.vertices, atol=1e-7)
    beta = np.random.default_rng(0).normal(size=10)
    vertices, joints = model.pose(identity, beta)
    assert np.allclose(joints, model.rest_joints(beta), atol=1e-7)
    assert np.allclose(vertices, model.rest_vertices(beta), atol=1e-7)


def test_shape_space_is_linear_and_keeps_tips_on_the_mesh(model):
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=10), rng.normal(size=10)
    assert np.allclose(model.rest_joints(a + b) - model.rest_joints(a), model.rest_joints(b) - model.joint_template)
    betas = rng.normal(size=(5, 10))
    tips = model.rest_joints(betas)[:, list(TIP_JOINTS)]
    assert np.allclose(tips, model.rest_vertices(betas)[:, model.fingertip_vertex_ids], atol=1e-6)
    lengths = kinematics.reference_length(model.rest_joints(2.0 * np.eye(10)))
    assert np.all((lengths > 0.06) & (lengths < 0.14))


def test_posed_hand_keeps_bone_lengths(model):
    rng = np.random.default_rng(2)
    quat_global = rotations.normalize(rng.normal(size=(4, 21, 4)))
    vertices, joints = model.pose(quat_global)
    rest_lengths = np.linalg.norm(kinematics.bone_vectors(model.joint_template), axis=-1)
    assert np.allclose(np.linalg.norm(kinematics.bone_vectors(joints), axis=-1), rest_lengths, atol=1e-7)
    assert vertices.shape == (4, len(model.vertices), 3)


def test_save_and_load_round_trip(model, tmp_path):
    path = tmp_path / "copy.npz"
    model.save(path)
    loaded = HandModel.load(path)
    assert np.array_equal(loaded.vertices, model.vertices)
    assert np.array_equal(loaded.skin_weights, model.skin_weights)
    assert loaded.source == model.source and loaded.hand == "right"


def test_bad_files_name_the_file_and_field(model, tmp_path):
    with pytest.raises(HandModelError, match=r"missing\.npz"):
        HandModel.load(tmp_path / "missing.npz")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip")
    with pytest.raises(HandModelError, match=r"garbage\.npz"):
        HandModel.load(garbage)
    partial = tmp_path / "partial.npz"
    np.savez(partial, vertices=model.vertices)
    with pytest.raises(HandModelError, match="lacks faces"):
        HandModel.load(partial)
    wrong = tmp_path / "wrong.npz"
    arrays = {name: np.asarray(getattr(model, name)) for name in ("faces", "joint_template", "joint_shapedirs")}
    np.savez(
        wrong,
        vertices=model.vertices,
        skin_weights=model.skin_weights[:, :15],
        shapedirs=model.shapedirs,
        fingertip_vertex_ids=model.fingertip_vertex_ids,
        **arrays,
    )
    with pytest.raises(HandModelError, match="skin_weights has shape"):
        HandModel.load(wrong)
