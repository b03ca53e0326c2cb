"""The converter of MediaPipe's hand models: each torch rebuild against the TFLite interpreter on real-looking
images (frames of the bundled sample clip: a rendered hand over a photo), and the spec's round trips."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from ai_edge_litert.interpreter import Interpreter

from addon.core.assets import asset_path
from training.convert.mediapipe_wheel import MODELS, MediaPipeWheelError, mediapipe_wheel, read_model
from training.convert.tflite_graph import GraphSpec, read_tflite
from training.convert.torch_graph import TfliteModule

SAMPLE_FRAMES = (0, 45, 89)


def sample_frames() -> list[np.ndarray]:
    """RGB frames ``SAMPLE_FRAMES`` of the sample clip and their true joints ``(21, 2)`` in pixels."""
    capture = cv2.VideoCapture(str(asset_path("samples/hand.mp4")))
    frames = []
    for index in range(max(SAMPLE_FRAMES) + 1):
        ok, frame = capture.read()
        assert ok
        if index in SAMPLE_FRAMES:
            frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    return frames


def model_inputs(name: str) -> np.ndarray:
    """``(3, S, S, 3)`` float in [0, 1]: for a landmark model the square twice the hand's joint box, for a palm
    detector the whole frame letterboxed (as MediaPipe feeds each)."""
    truth = np.load(asset_path("samples/hand_truth.npz"))
    size = 224 if name.startswith("hand_landmark") else 192
    images = []
    for frame, index in zip(sample_frames(), SAMPLE_FRAMES, strict=True):
        if size == 224:
            uv = truth["joints_uv"][index]
            centre, side = (uv.min(0) + uv.max(0)) / 2, 2 * float(np.max(uv.max(0) - uv.min(0)))
            x0, y0 = (centre - side / 2).astype(int)
            padded = cv2.copyMakeBorder(frame, 400, 400, 400, 400, cv2.BORDER_CONSTANT)
            frame = padded[y0 + 400 : y0 + 400 + int(side), x0 + 400 : x0 + 400 + int(side)]
        else:
            height, width = frame.shape[:2]
            side = max(height, width)
            frame = cv2.copyMakeBorder(frame, 0, side - height, 0, side - width, cv2.BORDER_CONSTANT)
        images.append(cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA))
    return np.stack(images).astype(np.float32) / 255.0


@pytest.fixture(scope="module")
def wheel() -> Path:
    return mediapipe_wheel()


@pytest.mark.parametrize("name", sorted(MODELS))
def test_converted_model_matches_the_tflite_interpreter(wheel, name):
    data = read_model(name, wheel)
    spec, constants = read_tflite(data)
    module = TfliteModule(spec, constants).eval()
    images = model_inputs(name)
    interpreter = Interpreter(model_content=data)
    interpreter.allocate_tensors()
    by_name = {detail["name"]: detail["index"] for detail in interpreter.get_output_details()}
    for image in images:
        interpreter.set_tensor(interpreter.get_input_details()[0]["index"], image[None])
        interpreter.invoke()
        with torch.no_grad():
            outputs = module(torch.from_numpy(image[None]))
        for tensor, output in zip(spec.outputs, outputs, strict=True):
            expected = interpreter.get_tensor(by_name[spec.names[tensor]])
            got = output.numpy()
            if expected.shape[-1] == 1:  # a score's logit (palm) or probability (landmark heads)
                if name.startswith("palm"):
                    expected, got = 1 / (1 + np.exp(-expected)), 1 / (1 + np.exp(-got))
                assert np.max(np.abs(got - expected)) <= 1e-4
            elif expected.shape[-1] == 63 and tensor == spec.outputs[-1]:  # world landmarks, metres
                assert np.max(np.abs(got - expected)) <= 1e-5
            else:  # landmarks, boxes and palm keypoints: input pixels
                assert np.max(np.abs(got - expected)) <= 0.01
    if name.startswith("hand_landmark"):  # the crops hold a hand, and the rebuilt net says so
        assert float(outputs[1].min()) > 0.5


def test_spec_and_weights_round_trip(wheel):
    spec, constants = read_tflite(read_model("hand_landmark_full", wheel))
    again = GraphSpec.from_json(json.loads(json.dumps(spec.to_json())))
    assert again == spec
    original = TfliteModule(spec, constants).eval()
    rebuilt = TfliteModule(again).eval()
    rebuilt.load_state_dict(original.state_dict())
    image = torch.from_numpy(model_inputs("hand_landmark_full")[:1])
    with torch.no_grad():
        for a, b in zip(original(image), rebuilt(image), strict=True):
            assert torch.equal(a, b)


def test_run_goes_on_from_a_fed_feature(wheel):
    spec, constants = read_tflite(read_model("hand_landmark_full", wheel))
    module = TfliteModule(spec, constants).eval()
    image = torch.from_numpy(model_inputs("hand_landmark_full")[1:2])
    feature = spec.tensor("model_1/model/add_1/add")
    landmarks = spec.outputs[0]
    with torch.no_grad():
        whole = module.run({spec.inputs[0]: image}, [feature, landmarks], nhwc_inputs=True)
        assert whole[feature].shape == (1, 40, 28, 28)
        rest = module.run({feature: whole[feature]}, [landmarks])
    assert torch.equal(rest[landmarks], whole[landmarks])
    with pytest.raises(KeyError, match="cannot compute"):
        module.run({}, [landmarks])


def test_a_model_that_is_not_the_recorded_file_is_refused(tmp_path):
    member, _ = MODELS["palm_detection_full"]
    fake = tmp_path / "mediapipe.whl"
    with zipfile.ZipFile(fake, "w") as archive:
        archive.writestr(member, b"not a model")
    with pytest.raises(MediaPipeWheelError, match="sha256 differs"):
        read_model("palm_detection_full", fake)
    with pytest.raises(MediaPipeWheelError, match="cannot read"):
        read_model("hand_landmark_full", fake)
    with pytest.raises(MediaPipeWheelError, match="unknown MediaPipe model"):
        read_model("face_mesh", fake)
