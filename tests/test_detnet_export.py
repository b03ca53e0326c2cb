import json

import numpy as np
import onnxruntime
import pytest

from addon.core.assets import SAMPLE_CLIP, SAMPLE_TRUTH, asset_path
from addon.core.capture_result import CaptureResult
from addon.core.crop_framing import CropFraming
from addon.core.model_contract import DETNET_CONTRACT, check_contract, detnet_contract
from addon.inference.frame_source import FrameRange, open_frame_source
from addon.inference.runners import DetNetRunner
from addon.inference.tracker import framed_box
from training.export.export_model import export_detnet, readout_parity, sample_hand_crops
from training.export.metadata import read_metadata
from training.models.landmark_detnet import FRAMING


def test_untrained_detnet_exports_with_its_contract(tmp_path):
    out = tmp_path / "detnet.onnx"
    assert export_detnet(None, "lite", out) <= 1e-4
    check_contract(read_metadata(out), DETNET_CONTRACT, str(out))
    assert CropFraming.from_metadata(read_metadata(out)) == CropFraming()
    session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    crops = np.random.default_rng(0).uniform(0, 255, size=(3, 128, 128, 3)).astype(np.float32)
    uv, xyz, confidence = session.run(None, {"images": crops})
    assert uv.shape == (3, 21, 2) and xyz.shape == (3, 21, 3) and confidence.shape == (3, 21)
    assert np.all((uv >= -0.5) & (uv <= 127.5))


def test_readout_parity_tolerates_a_few_argmax_ties_only():
    rng = np.random.default_rng(1)
    uv, xyz, confidence = rng.uniform(0, 127, (4, 21, 2)), rng.normal(size=(4, 21, 3)), rng.uniform(size=(4, 21))
    one_tie = uv.copy(), xyz.copy()
    one_tie[0][0, 3] += 4.0  # a neighbouring cell won the argmax
    one_tie[1][0, 3] += 1.0
    assert readout_parity((uv, xyz, confidence), (*one_tie, confidence)) == pytest.approx(0.0)
    many_ties = uv.copy()
    many_ties[:, :3] += 4.0  # 12 of 84 joints: more than a tenth
    assert readout_parity((uv, xyz, confidence), (many_ties, xyz, confidence)) == pytest.approx(4.0 / 500.0)
    assert readout_parity((uv, xyz, confidence), (uv, xyz, confidence + 0.01)) == pytest.approx(0.01)
    assert readout_parity((uv, xyz, confidence), (uv + 0.05, xyz, confidence)) == pytest.approx(0.05 / 500.0)
    assert readout_parity((uv, xyz, confidence), (uv, xyz + 0.01, confidence)) == pytest.approx(0.01 / 10.0)


def test_a_trained_detnets_parity_crops_hold_the_sample_clips_hand():
    crops = sample_hand_crops().numpy()
    truth = CaptureResult.load(asset_path(SAMPLE_TRUTH))
    assert crops.shape == (2, 128, 128, 3) and crops.dtype == np.float32
    frames = open_frame_source(asset_path(SAMPLE_CLIP), FrameRange(end=46)).frames()
    images = [frame.image for frame in frames if frame.index in (0, 45)]
    for crop, image, joints in zip(crops, images, truth.joints_uv[[0, 45]], strict=True):
        box = framed_box(joints, CropFraming(), 0.0)
        inside = box.from_frame(joints)
        assert np.all((inside > 10) & (inside < 118))
        assert np.array_equal(crop, box.extract(image).astype(np.float32))
        assert crop.std() > 20.0


def test_a_mediapipe_detnet_exports_its_heads_and_framing_and_the_runner_reads_them(tmp_path):
    out = tmp_path / "detnet.onnx"
    assert export_detnet(None, "mediapipe", out) <= 1e-4
    metadata = read_metadata(out)
    check_contract(metadata, detnet_contract(FRAMING, heads=True), str(out))
    source = json.loads(metadata["source"])
    assert source["wheel"].startswith("mediapipe-0.10.21") and len(source["sha256"]) == 64
    assert metadata["readout.uv_source"] == "heatmaps" and metadata["licence"].startswith("Apache-2.0")
    runner = DetNetRunner(out)
    assert runner.framing == FRAMING and runner.has_heads and runner.crop_size == 224
    found = runner(sample_hand_crops(FRAMING).numpy().astype(np.uint8))
    assert found.uv.shape == (2, 21, 2) and found.presence.shape == found.handedness.shape == (2,)
    # The kept heads are MediaPipe's, untouched: the sample's rendered hand is there, and it is a right hand.
    blank = runner(np.zeros((1, 224, 224, 3), np.uint8))
    assert found.presence.mean() > 0.5 > 0.05 > blank.presence[0] and np.all(found.handedness > 0.5)
    with pytest.raises(ValueError, match="224, 224, 3"):
        runner(np.zeros((1, 128, 128, 3), np.uint8))


def test_a_mediapipe_detnet_exports_with_its_joints_read_near_mediapipes_landmarks(tmp_path):
    # The gated read-out runs both others (DetNet's peak, and its maps near MediaPipe's landmark) in the graph.
    out = tmp_path / "gated.onnx"
    assert export_detnet(None, "mediapipe", out, uv_source="gated") <= 1e-4
    assert read_metadata(out)["readout.uv_source"] == "gated"
    found = DetNetRunner(out)(sample_hand_crops(FRAMING).numpy().astype(np.uint8))
    assert found.uv.shape == (2, 21, 2) and np.all((found.uv > 0.0) & (found.uv < 224.0))
