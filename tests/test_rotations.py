import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from addon.core import frame_blocks, rotations


def random_quats(rng, count):
    return rotations.canonical(rotations.normalize(rng.normal(size=(count, 4))))


def to_scipy(q):
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def from_scipy(rotation):
    return rotations.canonical(rotation.as_quat()[..., [3, 0, 1, 2]])


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def test_matrix_conversion_matches_scipy(rng):
    q = random_quats(rng, 500)
    assert np.allclose(rotations.to_matrix(q), to_scipy(q).as_matrix(), atol=1e-12)
    matrices = Rotation.random(500, random_state=3).as_matrix()
    assert np.allclose(rotations.from_matrix(matrices), from_scipy(Rotation.from_matrix(matrices)), atol=1e-10)


def test_from_matrix_near_half_turns(rng):
    # Rotations by ~π about each axis make w ≈ 0: the badly conditioned case for naive formulas.
    axes = rotations.normalize(rng.normal(size=(200, 4)))[:, 1:]
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    rotvecs = axes * (np.pi - rng.uniform(0, 1e-6, size=(200, 1)))
    matrices = Rotation.from_rotvec(rotvecs).as_matrix()
    recovered = rotations.to_matrix(rotations.from_matrix(matrices))
    assert np.allclose(recovered, matrices, atol=1e-9)


def test_axis_angle_matches_scipy(rng):
    rotvecs = rng.normal(size=(500, 3))
    rotvecs *= rng.uniform(0, np.pi, size=(500, 1)) / np.linalg.norm(rotvecs, axis=-1, keepdims=True)
    q = rotations.from_axis_angle(rotvecs)
    assert np.allclose(rotations.canonical(q), from_scipy(Rotation.from_rotvec(rotvecs)), atol=1e-12)
    assert np.allclose(rotations.to_axis_angle(q), rotvecs, atol=1e-10)
    tiny = np.array([[1e-10, -2e-10, 3e-11]])
    assert np.allclose(rotations.to_axis_angle(rotations.from_axis_angle(tiny)), tiny, atol=1e-18)


def test_product_inverse_and_rotate_match_scipy(rng):
    a, b = random_quats(rng, 300), random_quats(rng, 300)
    vectors = rng.normal(size=(300, 3))
    assert np.allclose(rotations.canonical(rotations.multiply(a, b)), from_scipy(to_scipy(a) * to_scipy(b)), atol=1e-12)
    assert np.allclose(rotations.rotate(a, vectors), to_scipy(a).apply(vectors), atol=1e-12)
    identity = rotations.multiply(a, rotations.inverse(a))
    assert np.allclose(identity, rotations.identity_quat((300,)), atol=1e-12)
    scaled = 3.0 * a
    assert np.allclose(rotations.multiply(scaled, rotations.inverse(scaled)), rotations.identity_quat((300,)))


def test_slerp_matches_scipy(rng):
    a, b = random_quats(rng, 1)[0], random_quats(rng, 1)[0]
    times = np.linspace(0, 1, 11)
    reference = Slerp([0, 1], to_scipy(np.stack((a, b))))(times)
    ours = rotations.slerp(a[None], b[None], times)
    assert np.allclose(rotations.angle_between(ours, from_scipy(reference)), 0.0, atol=1e-6)
    assert np.allclose(rotations.slerp(a, a, 0.5), a)


def test_angle_between_is_sign_invariant(rng):
    q = random_quats(rng, 50)
    turn = rotations.from_axis_angle(np.array([0.0, 0.0, 0.3]))
    assert np.allclose(rotations.angle_between(q, -q), 0.0, atol=1e-6)
    assert np.allclose(rotations.angle_between(q, rotations.multiply(q, turn)), 0.3)


def test_continuity_flips_only_signs(rng):
    steps = rotations.from_axis_angle(np.linspace(0, 6 * np.pi, 200)[:, None] * np.array([0.0, 1.0, 0.0]))
    flipped = np.where(rng.random((200, 1)) < 0.5, -steps, steps)
    continuous = rotations.make_continuous(flipped[:, None, :], axis=0)[:, 0]
    assert np.all(np.sum(continuous[1:] * continuous[:-1], axis=-1) > 0)
    assert np.allclose(rotations.angle_between(continuous, steps), 0.0, atol=1e-6)
    assert np.array_equal(continuous[0], flipped[0])


def test_two_vectors_and_mirror(rng):
    source, target = rng.normal(size=(100, 3)), rng.normal(size=(100, 3))
    q = rotations.from_two_vectors(source, target)
    rotated = rotations.rotate(q, source)
    unit_target = target / np.linalg.norm(target, axis=-1, keepdims=True)
    assert np.allclose(rotated / np.linalg.norm(rotated, axis=-1, keepdims=True), unit_target, atol=1e-10)
    opposite = rotations.from_two_vectors(np.array([1.0, 0, 0]), np.array([-1.0, 0, 0]))
    assert np.allclose(rotations.rotate(opposite, np.array([1.0, 0, 0])), [-1.0, 0, 0], atol=1e-12)
    # Mirroring x → −x: M R M with M = diag(−1, 1, 1).
    mirror = np.diag([-1.0, 1.0, 1.0])
    q = random_quats(rng, 20)
    assert np.allclose(rotations.to_matrix(rotations.mirror_x(q)), mirror @ rotations.to_matrix(q) @ mirror)


def test_in_place_continuity_and_normalising_give_the_copies_values():
    rng = np.random.default_rng(5)
    quats = rng.normal(size=(40, 21, 4))
    quats[7, 3] = 0.0
    for function in (rotations.make_continuous, rotations.normalize):
        expected = function(quats)
        overwritten = quats.copy()
        assert function(overwritten, in_place=True) is overwritten
        assert np.array_equal(overwritten, expected)
    assert np.array_equal(rotations.normalize(quats)[7, 3], [1.0, 0.0, 0.0, 0.0])
    continuous = rotations.make_continuous(quats)
    assert np.all(np.sum(continuous[1:] * continuous[:-1], axis=-1) >= 0.0)
    along_second = rotations.make_continuous(quats.transpose(1, 0, 2).copy(), axis=1, in_place=True)
    assert np.array_equal(along_second, continuous.transpose(1, 0, 2))


def test_in_place_refuses_an_array_it_would_only_copy():
    single = np.ones((3, 2, 4), dtype=np.float32)
    for function in (rotations.make_continuous, rotations.normalize):
        with pytest.raises(TypeError, match="float64"):
            function(single, in_place=True)


def test_continuity_carried_across_blocks_equals_one_pass(monkeypatch):
    quats = np.random.default_rng(6).normal(size=(50, 21, 4))
    expected = rotations.make_continuous(quats)
    follows = rotations.make_continuous(quats[20:], previous=-expected[19])
    assert np.array_equal(follows, -expected[20:])  # the first follows the element before it
    monkeypatch.setattr(frame_blocks, "BLOCK_FRAMES", 7)
    blocked = quats.copy()
    assert rotations.make_sequence_continuous(blocked) is blocked
    assert np.array_equal(blocked, expected)
