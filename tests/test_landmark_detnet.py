"""DetNet on MediaPipe's landmark trunk: its outputs, what is frozen, the distillation, and a tiny training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from training.convert.torch_graph import TfliteModule
from training.data.detnet_data import ToyHandConfig, ToyHandDataset
from training.losses.lwf import DistillationWeights, FrozenOriginal, distillation_losses
from training.models.detnet import DetNetConfig, readout
from training.models.landmark_detnet import (
    FRAMING,
    MAP_SIZE,
    MAP_STRIDE,
    TRUNK_LEARNING_RATE_SCALE,
    LandmarkDetNet,
    LandmarkDetNetOutput,
    anchored_readout,
    landmark_graph,
)
from training.runs.loop import LoopConfig, load_checkpoint, parameter_groups, train
from training.train_detnet import DetNetTask

CONFIG = DetNetConfig(variant="mediapipe")


@pytest.fixture(scope="module")
def toy() -> ToyHandDataset:
    return ToyHandDataset(ToyHandConfig(crop_size=FRAMING.size))


@pytest.fixture(scope="module")
def model() -> LandmarkDetNet:
    torch.manual_seed(0)
    return LandmarkDetNet(CONFIG).eval()


def test_outputs_have_the_documented_shapes_and_the_kept_heads_are_mediapipes(model, toy):
    images = toy.batch(np.random.default_rng(0), 2)["images"]
    with torch.no_grad():
        output = model(images)
        spec, constants = landmark_graph()
        original = TfliteModule(spec, constants).eval()(images.float() / 255.0)
    assert output.heatmaps.shape == (2, 21, MAP_SIZE, MAP_SIZE)
    assert output.location_maps.shape == output.delta_maps.shape == (2, 21, 3, MAP_SIZE, MAP_SIZE)
    assert output.landmarks.shape == output.world.shape == (2, 21, 3)
    assert output.presence.shape == output.handedness.shape == (2,)
    # Untrained, the kept heads are the converted network's own outputs.
    torch.testing.assert_close(output.landmarks.reshape(2, 63), original[0])
    torch.testing.assert_close(output.presence, original[1].reshape(2))
    torch.testing.assert_close(output.world.reshape(2, 63), original[3])
    uv, _, confidence = readout(output, MAP_STRIDE)
    assert uv.shape == (2, 21, 2) and bool(((confidence > 0) & (confidence < 1)).all())
    with pytest.raises(ValueError, match="224, 224, 3"):
        model(torch.zeros(1, 128, 128, 3))


def test_distillation_is_zero_for_the_untrained_net_and_grows_as_it_drifts(model, toy):
    images = toy.batch(np.random.default_rng(1), 2)["images"]
    original = FrozenOriginal()
    with torch.no_grad():
        output = model(images)
        terms = distillation_losses(output, original, DistillationWeights())
        assert all(abs(float(value)) < 1e-6 for value in terms.values())
        drifted = output._replace(landmarks=output.landmarks + 8.0, presence=1.0 - output.presence)
        moved = distillation_losses(drifted, original, DistillationWeights())
    assert float(moved["lwf_landmarks"]) == pytest.approx(0.5, abs=1e-4)  # smooth L1 of one cell
    assert float(moved["lwf_presence"]) > 0.1 and float(moved["lwf_world"]) == pytest.approx(0.0, abs=1e-6)


def test_trunk_learns_slower_and_its_first_stages_not_at_all(model):
    groups = parameter_groups(model, 1e-3)
    assert [group["lr"] for group in groups] == [pytest.approx(1e-3 * TRUNK_LEARNING_RATE_SCALE), 1e-3]
    frozen = {id(p) for p in model.frozen_parameters()}
    optimised = {id(p) for group in groups for p in group["params"]}
    assert frozen and not frozen & optimised
    assert len(optimised) + len(frozen) == len(list(model.parameters()))


def test_a_tiny_training_moves_only_what_it_should(tmp_path, toy, one_thread):
    task = DetNetTask(CONFIG, toy)
    config = LoopConfig(steps=2, batch_size=2, learning_rate=1e-3, warmup_steps=1, checkpoint_every=2, log_every=1)
    result = train(task, config, tmp_path / "run", progress=False)
    torch.manual_seed(0)
    start = LandmarkDetNet(CONFIG)
    frozen_names = {name for name, p in start.named_parameters() if not p.requires_grad}
    trained = dict(result.model.named_parameters())
    for name, parameter in start.named_parameters():
        moved = not torch.equal(parameter, trained[name])
        assert moved != (name in frozen_names), name
    checkpoint = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert checkpoint["model_config"]["variant"] == "mediapipe"
    assert checkpoint["data"]["distillation"] == {"landmarks": 1.0, "world": 1.0, "presence": 1.0, "handedness": 1.0}
    assert {"lwf", "lwf_landmarks", "heatmap"} <= set(result.metrics)
    rebuilt = LandmarkDetNet(CONFIG, pretrained=False)
    rebuilt.load_state_dict(checkpoint["model"])
    pairs = zip(rebuilt.state_dict().values(), result.model.state_dict().values(), strict=True)
    assert all(torch.equal(a, b) for a, b in pairs)


def test_a_cut_at_14_freezes_the_14_stage_too_and_distils_from_there(toy):
    torch.manual_seed(0)
    model = LandmarkDetNet(DetNetConfig(variant="mediapipe", frozen_until=14)).eval()
    assert len(model.frozen_parameters()) > len(LandmarkDetNet(CONFIG).frozen_parameters())
    images = toy.batch(np.random.default_rng(2), 2)["images"]
    with torch.no_grad():
        output = model(images)
        assert output.frozen_features.shape == (2, 112, 14, 14)
        terms = distillation_losses(output, FrozenOriginal(), DistillationWeights())
    assert all(abs(float(value)) < 1e-6 for value in terms.values())


def test_a_cut_at_7_freezes_the_whole_trunk_and_leaves_detnets_heads_to_learn(toy):
    torch.manual_seed(0)
    model = LandmarkDetNet(DetNetConfig(variant="mediapipe", frozen_until=7))
    cut_at_14 = LandmarkDetNet(DetNetConfig(variant="mediapipe", frozen_until=14), pretrained=False)
    assert len(model.frozen_parameters()) > len(cut_at_14.frozen_parameters())
    images = toy.batch(np.random.default_rng(2), 2)["images"]
    output = model(images)
    assert output.frozen_features.shape == (2, 192, 7, 7)
    (output.heatmaps.sum() + output.location_maps.sum()).backward()
    assert model.laterals["7"][0].weight.grad is not None
    # DetNet's losses reach no trunk weight: what trains there are only MediaPipe's own heads, under distillation.
    assert all(p.grad is None for p in model.trunk.parameters())
    with pytest.raises(ValueError, match="frozen_until"):
        LandmarkDetNet(DetNetConfig(variant="mediapipe", frozen_until=56))


def test_the_anchored_readout_reads_the_maps_near_mediapipes_landmark_and_falls_back_to_it():
    cells = torch.arange(MAP_SIZE, dtype=torch.float32)
    rows, cols = torch.meshgrid(cells, cells, indexing="ij")

    def peak(row: float, col: float, height: float) -> torch.Tensor:
        return height * torch.exp(-((rows - row) ** 2 + (cols - col) ** 2) / 2.0)

    heatmaps = torch.zeros(1, 21, MAP_SIZE, MAP_SIZE)
    heatmaps[0, 0] = peak(10.0, 12.0, 0.6) + peak(22.0, 3.0, 0.9)  # the true joint near the landmark, a stronger one
    locations = torch.zeros(1, 21, 3, MAP_SIZE, MAP_SIZE)
    locations[0, 0, 0] = 1.0
    landmarks = torch.zeros(1, 21, 3)
    landmarks[0, :, :2] = torch.tensor([11.0, 9.0]) * MAP_STRIDE + 3.5  # crop pixels of cell (row 9, col 11)
    zeros = torch.zeros(1)
    output = LandmarkDetNetOutput(heatmaps, locations, locations, landmarks, zeros, zeros, landmarks, torch.zeros(1, 1))
    uv, xyz, confidence = anchored_readout(output)
    np.testing.assert_allclose(uv[0, 0].numpy(), np.array([12.0, 10.0]) * MAP_STRIDE + 3.5, atol=0.6)
    assert float(confidence[0, 0]) == pytest.approx(0.6, abs=1e-3) and float(xyz[0, 0, 0]) == pytest.approx(1.0)
    plain, _, _ = readout(output, MAP_STRIDE)
    np.testing.assert_allclose(plain[0, 0].numpy(), np.array([3.0, 22.0]) * MAP_STRIDE + 3.5, atol=0.6)
    # A joint whose heatmap is empty near its landmark keeps the landmark.
    np.testing.assert_allclose(uv[0, 5].numpy(), landmarks[0, 5, :2].numpy(), atol=1e-4)
    assert float(confidence[0, 5]) == 0.0
