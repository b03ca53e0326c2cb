import numpy as np
import onnxruntime
import pytest

from addon.core.model_contract import DETNET_CONTRACT, check_contract
from training.export import read_metadata
from training.export_model import export_detnet, readout_parity


def test_untrained_detnet_exports_with_its_contract(tmp_path):
    out = tmp_path / "detnet.onnx"
    assert export_detnet(None, "lite", out) <= 1e-4
    check_contract(read_metadata(out), DETNET_CONTRACT, str(out))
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
