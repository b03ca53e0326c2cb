"""DetNet: the contract of both variants, the read-out, targets and losses, toy data, and a tiny training."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from addon.core.kinematics import bone_directions
from addon.core.skeleton import NUM_JOINTS, REFERENCE_BONE, ROOT_JOINT
from training.data.detnet_data import ToyHandConfig, ToyHandDataset
from training.losses.detnet_losses import DetNetLossWeights, delta_targets, detnet_losses, heatmap_loss, heatmap_targets
from training.models.detnet import (
    MAP_SIZE,
    MAP_STRIDE,
    READOUT_RADIUS,
    DetNet,
    DetNetConfig,
    DetNetInference,
    DetNetMaps,
    cell_to_crop_pixels,
    readout,
)
from training.runs.loop import LoopConfig, load_checkpoint, train
from training.train_detnet import DetNetTask, main

REPOSITORY = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One intra-op thread: on a two-core machine shared with other work, more threads only contend."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def models():
    torch.manual_seed(0)
    return {variant: DetNet(DetNetConfig(variant)).eval() for variant in ("lite", "paper")}


@pytest.mark.parametrize("variant, batch", [("lite", 3), ("paper", 1)])
def test_maps_and_readout_have_the_contracted_shapes_for_uint8_and_float(models, variant, batch):
    model = models[variant]
    images = torch.randint(0, 256, (batch, 128, 128, 3), dtype=torch.uint8)
    with torch.no_grad():
        from_uint8 = model(images)
        from_float = model(images.float())
    assert from_uint8.heatmaps.shape == (batch, NUM_JOINTS, 32, 32)
    assert from_uint8.delta_maps.shape == (batch, NUM_JOINTS, 3, 32, 32)
    assert from_uint8.location_maps.shape == (batch, NUM_JOINTS, 3, 32, 32)
    for a, b in zip(from_uint8, from_float, strict=True):
        assert a.dtype == torch.float32
        torch.testing.assert_close(a, b)
    assert from_uint8.heatmaps.min() > 0.0 and from_uint8.heatmaps.max() < 1.0
    with torch.no_grad():
        uv, xyz, confidence = DetNetInference(model)(images)
    assert uv.shape == (batch, NUM_JOINTS, 2) and xyz.shape == (batch, NUM_JOINTS, 3)
    assert confidence.shape == (batch, NUM_JOINTS)
    assert (uv >= -0.5).all() and (uv <= 127.5).all()
    torch.testing.assert_close(confidence, from_uint8.heatmaps.flatten(2).max(dim=2).values)


def test_wrong_input_shape_is_refused(models):
    with pytest.raises(ValueError, match=r"\(N, 128, 128, 3\)"):
        models["lite"](torch.zeros(1, 3, 128, 128))


def test_paper_variant_has_the_reference_size_and_feature_volume(models):
    model = models["paper"]
    parameters = sum(p.numel() for p in model.parameters())
    assert 10e6 <= parameters <= 16e6
    with torch.no_grad():
        features = model.features(torch.zeros(1, 128, 128, 3, dtype=torch.uint8))
    assert features.shape == (1, 256, 32, 32)


def test_lite_variant_fits_the_flop_budget(models):
    counter = FlopCounterMode(display=False)
    with counter, torch.no_grad():
        models["lite"](torch.zeros(1, 128, 128, 3, dtype=torch.uint8))
    assert counter.get_total_flops() <= 1.5e9


def gaussian_maps(centres_cells: torch.Tensor, sigma: float) -> torch.Tensor:
    """``(N, 21, 2)`` (column, row) peak positions in cells → ``(N, 21, 32, 32)`` Gaussians of height 1."""
    cells = torch.arange(MAP_SIZE, dtype=torch.float64)
    du = (cells - centres_cells[..., 0, None]) ** 2
    dv = (cells - centres_cells[..., 1, None]) ** 2
    return torch.exp(-(dv[..., :, None] + du[..., None, :]) / (2 * sigma**2)).float()


def crop_pixels_to_cells(uv: torch.Tensor) -> torch.Tensor:
    """The inverse of ``cell_to_crop_pixels``: crop pixels → map coordinates in cells."""
    return (uv + 0.5) / MAP_STRIDE - 0.5


def linear_locations(batch: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Location maps ``(batch, 21, 3, 32, 32)`` that are ``a · column + b · row + c`` per joint and axis, and
    the ``(batch, 21, 3, 3)`` coefficients ``(a, b, c)``."""
    coefficients = torch.randn(batch, NUM_JOINTS, 3, 3, generator=generator)
    cells = torch.arange(MAP_SIZE, dtype=torch.float32)
    a, b, c = (coefficients[..., k, None, None] for k in range(3))
    return a * cells[None, :] + b * cells[:, None] + c, coefficients


def location_at(coefficients: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """``linear_locations``' value at crop pixels ``uv`` ``(batch, 21, 2)``: ``(batch, 21, 3)``."""
    column, row = crop_pixels_to_cells(uv).unbind(-1)
    return coefficients[..., 0] * column[..., None] + coefficients[..., 1] * row[..., None] + coefficients[..., 2]


@pytest.mark.parametrize("sigma", [1.0, 1.3])
def test_readout_recovers_gaussian_peaks_and_the_locations_under_them(sigma):
    generator = torch.Generator().manual_seed(3)
    batch = 4
    lowest, highest = READOUT_RADIUS, MAP_SIZE - 1 - READOUT_RADIUS
    centres = lowest + (highest - lowest) * torch.rand(batch, NUM_JOINTS, 2, generator=generator, dtype=torch.float64)
    heatmaps = 0.9 * gaussian_maps(centres, sigma)
    locations, coefficients = linear_locations(batch, generator)
    peaks = centres.round().long()
    n, j = torch.meshgrid(torch.arange(batch), torch.arange(NUM_JOINTS), indexing="ij")

    uv, xyz, confidence = readout(DetNetMaps(heatmaps, torch.zeros_like(locations), locations))

    expected_uv = (centres + 0.5) * 4 - 0.5
    assert torch.max(torch.abs(uv.double() - expected_uv)) < 0.01
    # The heatmap-weighted mean of a linear map is its value at the peak's centre, not at the peak cell.
    torch.testing.assert_close(xyz, location_at(coefficients, expected_uv.float()), atol=2e-3, rtol=0.0)
    torch.testing.assert_close(confidence, heatmaps[n, j, peaks[..., 1], peaks[..., 0]])


def test_readout_error_near_the_map_edge_stays_within_its_documented_bounds():
    columns = torch.linspace(0.0, MAP_SIZE - 1.0, 2 * NUM_JOINTS, dtype=torch.float64).reshape(2, NUM_JOINTS)
    centres = torch.stack((columns, torch.full_like(columns, 15.3)), dim=-1)
    centres[0, 0] = torch.tensor([0.0, 0.3])  # the corner cell: a window of that cell alone
    heatmaps = 0.9 * gaussian_maps(centres, 1.0)
    zeros = torch.zeros(2, NUM_JOINTS, 3, MAP_SIZE, MAP_SIZE)

    uv, _, _ = readout(DetNetMaps(heatmaps, zeros, zeros))

    error = (uv.double() - ((centres + 0.5) * 4 - 0.5)).abs()[..., 0]
    from_edge = torch.minimum(centres[..., 0].round(), MAP_SIZE - 1 - centres[..., 0].round())
    assert torch.all(error[from_edge >= 3] < 0.02)
    assert torch.all(error[(from_edge >= 1) & (from_edge <= 2)] < 1.0)
    edge_cells = centres[..., 0].round()[from_edge == 0]
    torch.testing.assert_close(uv[..., 0][from_edge == 0].double(), (edge_cells + 0.5) * 4 - 0.5)
    assert uv[0, 0].tolist() == [1.5, 1.5]


def two_peaks(distance: int) -> tuple[DetNetMaps, DetNetMaps]:
    """Maps of one Gaussian peak at cell (10, 10) with locations 1, and the same with a lower second peak
    ``distance`` cells to its right whose cells hold locations −1."""
    centres = torch.full((1, NUM_JOINTS, 2), 10.0, dtype=torch.float64)
    second = centres.clone()
    second[..., 0] += distance
    main_map, second_map = gaussian_maps(centres, 1.0), gaussian_maps(second, 1.0)
    ones = torch.ones(1, NUM_JOINTS, 3, MAP_SIZE, MAP_SIZE)
    locations = torch.where((second_map > main_map)[:, :, None], -ones, ones)
    return (
        DetNetMaps(0.9 * main_map, torch.zeros_like(ones), ones),
        DetNetMaps(torch.maximum(0.9 * main_map, 0.6 * second_map), torch.zeros_like(ones), locations),
    )


def test_readout_ignores_a_second_peak_outside_its_window():
    alone, with_second = two_peaks(READOUT_RADIUS + 5)
    for expected, found in zip(readout(alone), readout(with_second), strict=True):
        torch.testing.assert_close(found, expected, atol=1e-4, rtol=0.0)


def test_readout_is_pulled_towards_a_second_peak_inside_its_window():
    alone, with_second = two_peaks(2)
    (uv_alone, _, _), (uv, xyz, _) = readout(alone), readout(with_second)
    assert torch.all(uv[..., 0] > uv_alone[..., 0] + 1.0)
    torch.testing.assert_close(uv[..., 1], uv_alone[..., 1])
    assert torch.all((xyz < 0.9) & (xyz > -1.0))


def test_cell_centres_map_to_the_centre_of_their_four_pixels():
    assert cell_to_crop_pixels(torch.tensor([0.0, 31.0])).tolist() == [1.5, 125.5]


def test_heatmap_target_peaks_at_the_annotation_and_is_zero_for_missing_joints():
    generator = torch.Generator().manual_seed(5)
    uv = 4.0 + 120.0 * torch.rand(2, NUM_JOINTS, 2, generator=generator)
    uv[0, 3] = torch.tensor([-3.0, 60.0])  # outside the crop
    visible = torch.ones(2, NUM_JOINTS, dtype=torch.bool)
    visible[1, 7] = False
    targets = heatmap_targets(uv, visible)
    assert targets.shape == (2, NUM_JOINTS, 32, 32)
    assert targets[0, 3].abs().max() == 0.0 and targets[1, 7].abs().max() == 0.0
    zeros = torch.zeros(2, NUM_JOINTS, 3, 32, 32)
    found, _, peak = readout(DetNetMaps(targets, zeros, zeros))
    present = targets.flatten(2).amax(dim=2) > 0
    peak_cells = crop_pixels_to_cells(uv).round()
    inside = (peak_cells.amin(dim=-1) >= 3) & (peak_cells.amax(dim=-1) <= MAP_SIZE - 4)
    assert torch.max(torch.abs(found - uv)[present & inside]) < 0.05
    assert torch.max(torch.abs(found - uv)[present]) <= 2.0  # half a cell where the window shrinks at an edge
    centred = heatmap_targets(torch.tensor([[[1.5, 125.5]]]).expand(1, NUM_JOINTS, 2), visible[:1])
    assert torch.allclose(centred.flatten(2).amax(dim=2), torch.ones(1, NUM_JOINTS))
    assert 0.6 < peak[present].min() <= peak.max() <= 1.0


def perfect_maps(batch: dict[str, torch.Tensor]) -> DetNetMaps:
    heatmaps = heatmap_targets(batch["uv"], batch["visible"])
    shape = (*batch["xyz"].shape, 32, 32)
    deltas = delta_targets(batch["xyz"])[..., None, None].expand(shape)
    return DetNetMaps(heatmaps, deltas.clone(), batch["xyz"][..., None, None].expand(shape).clone())


@pytest.fixture(scope="module")
def toy_batch():
    return ToyHandDataset(ToyHandConfig(fraction_2d_only=0.0)).batch(np.random.default_rng(1), 2)


def test_losses_vanish_at_the_targets(toy_batch):
    losses = detnet_losses(perfect_maps(toy_batch), toy_batch)
    assert set(losses) == {"heatmap", "location", "delta", "total"}
    for value in losses.values():
        assert value.shape == () and float(value) < 1e-9


def test_cross_entropy_heatmap_term_is_least_at_the_targets_and_steeper_on_flat_maps(toy_batch):
    targets = heatmap_targets(toy_batch["uv"], toy_batch["visible"])
    at_targets = heatmap_loss(targets, targets, cross_entropy=True)
    for offset in (0.02, -0.02):
        assert heatmap_loss(targets, (targets + offset).clamp(0.0, 1.0), cross_entropy=True) > at_targets
    # On the flat maps of a fresh net (h = 0.01 everywhere) the cross-entropy's gradient with respect to the
    # logit is h − t, the squared error's 2 (h − t) h (1 − h): about 50 times smaller.
    logits = torch.full_like(targets, math.log(0.01 / 0.99), requires_grad=True)
    gradients = []
    for cross_entropy in (True, False):
        (gradient,) = torch.autograd.grad(heatmap_loss(targets, torch.sigmoid(logits), cross_entropy), logits)
        gradients.append(gradient.abs().max())
    assert gradients[0] > 40.0 * gradients[1]
    weights = DetNetLossWeights(heatmap_bce=True)
    assert float(detnet_losses(perfect_maps(toy_batch), toy_batch, weights)["heatmap"]) == pytest.approx(
        float(at_targets)
    )


def test_2d_only_samples_and_missing_joints_get_no_3d_loss(toy_batch):
    batch = {key: value.clone() for key, value in toy_batch.items()}
    batch["has_3d"][1] = False
    batch["xyz"][1] = float("nan")  # unknown 3D must not leak into the loss
    batch["visible"][0, 8] = False
    maps = perfect_maps(toy_batch)
    offset = DetNetMaps(*(m + 0.1 * torch.randn_like(m) for m in maps))
    leaves = DetNetMaps(*(m.clone().requires_grad_() for m in offset))
    losses = detnet_losses(leaves, batch)
    losses["total"].backward()
    heat, delta, location = (leaf.grad for leaf in leaves)
    assert torch.isfinite(losses["total"])
    assert delta[1].abs().max() == 0.0 and location[1].abs().max() == 0.0
    assert delta[0, 8].abs().max() == 0.0 and location[0, 8].abs().max() == 0.0
    assert delta[0].abs().max() > 0.0 and location[0].abs().max() > 0.0
    assert heat[1].abs().max() > 0.0
    # A batch's 3D terms are the per-sample sums over N: the 3D sample alone, halved.
    alone = detnet_losses(DetNetMaps(*(m[:1] for m in offset)), {key: value[:1] for key, value in batch.items()})
    assert math.isclose(float(losses["location"].detach()), 0.5 * float(alone["location"]), rel_tol=1e-5)
    assert math.isclose(float(losses["delta"].detach()), 0.5 * float(alone["delta"]), rel_tol=1e-5)


def test_the_logged_errors_count_only_visible_joints_and_samples_with_3d(toy_batch):
    batch = {key: value.clone() for key, value in toy_batch.items()}
    batch["has_3d"][1] = False
    batch["xyz"][1] = float("nan")  # 2D-only samples may carry NaN xyz
    batch["visible"][0, :10] = False
    noisy = DetNetMaps(*(m + 0.05 * torch.randn_like(m) for m in perfect_maps(toy_batch)))

    def model(images: torch.Tensor) -> DetNetMaps:
        return noisy

    terms = DetNetTask().losses(model, batch)
    uv, xyz, _ = readout(noisy)
    uv_error = (uv - batch["uv"]).norm(dim=-1)[batch["visible"]]
    xyz_error = (xyz - batch["xyz"]).norm(dim=-1)[batch["has_3d"]]
    assert float(terms["uv_px"]) == pytest.approx(float(uv_error.mean()), rel=1e-6)
    assert float(terms["xyz"]) == pytest.approx(float(xyz_error.mean()), rel=1e-6)
    batch["has_3d"][:] = False
    assert float(DetNetTask().losses(model, batch)["xyz"]) == 0.0


def test_toy_batches_are_deterministic_and_labelled_in_detnet_frame():
    dataset = ToyHandDataset()
    batch = dataset.batch(np.random.default_rng(7), 8)
    again = dataset.batch(np.random.default_rng(7), 8)
    assert all(torch.equal(batch[key], again[key]) for key in batch)
    assert batch["images"].shape == (8, 128, 128, 3) and batch["images"].dtype == torch.uint8
    assert batch["uv"].dtype == torch.float32 and batch["uv"].shape == (8, NUM_JOINTS, 2)
    assert batch["visible"].dtype == torch.bool and batch["has_3d"].dtype == torch.bool
    inside = ((batch["uv"] >= -0.5) & (batch["uv"] <= 127.5)).all(dim=-1)
    assert torch.equal(batch["visible"], inside) and inside.float().mean() > 0.9
    xyz = batch["xyz"][batch["has_3d"]].double().numpy()
    assert len(xyz) > 0 and not batch["xyz"][~batch["has_3d"]].any()
    np.testing.assert_allclose(xyz[:, ROOT_JOINT], 0.0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(xyz[:, REFERENCE_BONE[0]], axis=-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(delta_targets(torch.from_numpy(xyz)).numpy(), bone_directions(xyz), atol=1e-6)
    assert batch["images"].float().std() > 20.0


class FixedToyBatch:
    """One toy batch served at every step: a tiny training must be able to fit it."""

    def __init__(self, batch_size: int) -> None:
        self.fixed = ToyHandDataset(ToyHandConfig(fraction_2d_only=0.0)).batch(np.random.default_rng(0), batch_size)

    def description(self) -> dict[str, str]:
        return {"dataset": "one fixed toy batch"}

    def batch(self, generator: np.random.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        return self.fixed


def logged(run_dir: Path, column: str) -> list[float]:
    with (run_dir / "losses.csv").open(newline="") as file:
        return [float(row[column]) for row in csv.DictReader(file)]


def test_tiny_lite_training_lowers_the_loss(tmp_path):
    config = LoopConfig(steps=10, batch_size=2, learning_rate=3e-3, warmup_steps=1, log_every=1, checkpoint_every=10)
    result = train(DetNetTask(DetNetConfig("lite"), FixedToyBatch(2)), config, tmp_path, progress=False)
    totals = logged(tmp_path, "total")
    assert result.step == 10 and len(totals) == 10
    assert np.mean(totals[-3:]) < 0.8 * np.mean(totals[:3])
    assert {"heatmap", "location", "delta", "uv_px", "xyz"} <= set(result.metrics)
    assert (tmp_path / "losses.png").exists()


def test_training_resumes_from_its_checkpoint(tmp_path):
    task = DetNetTask(DetNetConfig("lite"), ToyHandDataset())
    config = LoopConfig(steps=2, batch_size=2, warmup_steps=1, log_every=1, checkpoint_every=2)
    train(task, config, tmp_path, progress=False)
    first = load_checkpoint(tmp_path / "checkpoint.pt")
    before = logged(tmp_path, "total")
    assert first["step"] == 2 and first["model_config"] == {"variant": "lite", "heatmap_prior": 0.01}
    assert first["data"]["dataset"] == "toy" and first["metrics"]["total"] == before[-1]
    result = train(task, dataclasses.replace(config, steps=4), tmp_path, progress=False)
    assert result.step == 4 and load_checkpoint(tmp_path / "checkpoint.pt")["step"] == 4
    assert logged(tmp_path, "step") == [1.0, 2.0, 3.0, 4.0]
    assert logged(tmp_path, "total")[:2] == before


def test_cli_refuses_a_run_folder_inside_the_repository():
    with pytest.raises(SystemExit):
        main(["--run-dir", str(REPOSITORY / "runs" / "detnet"), "--steps", "1"])
    assert not (REPOSITORY / "runs" / "detnet").exists()
