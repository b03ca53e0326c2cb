"""The restricted MANO pickle reader: the released layout loads, anything that could run code is refused."""

from __future__ import annotations

import builtins
import os
import pickle
import pickletools
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy import sparse

from addon.core.hand_model import HandModel
from addon.core.mano_pickle import ManoPickleError, load_mano_pickle
from tests.synthetic_mano import write_synthetic_mano_pickle


@pytest.fixture
def synthetic(tmp_path: Path) -> tuple[Path, dict[str, np.ndarray]]:
    path = tmp_path / "MANO_RIGHT.pkl"
    return path, write_synthetic_mano_pickle(path, np.random.default_rng(7))


def _globals_named(path: Path) -> set[str]:
    return {arg for op, arg, _ in pickletools.genops(path.read_bytes()) if op.name == "GLOBAL"}


def _dense_model(written: dict[str, np.ndarray]) -> dict[str, object]:
    """The model as a Python 3 user re-saving it would hold it: plain arrays, a scipy CSR regressor."""
    model: dict[str, object] = dict(written)
    model["J_regressor"] = sparse.csr_matrix(written["J_regressor"])
    return model


def test_synthetic_file_has_the_released_globals(synthetic):
    path, _ = synthetic
    assert _globals_named(path) == {
        "numpy.core.multiarray _reconstruct",
        "numpy ndarray",
        "numpy dtype",
        "scipy.sparse._csc csc_matrix",
        "chumpy.ch Ch",
        "chumpy.reordering Select",
        "__builtin__ set",
    }


def test_synthetic_model_loads_exactly(synthetic):
    path, written = synthetic
    loaded = load_mano_pickle(path)
    assert set(loaded) == set(written)
    for key, value in written.items():
        np.testing.assert_array_equal(loaded[key], value, err_msg=key)
    assert loaded["shapedirs"].shape == (778, 3, 10)
    assert loaded["J_regressor"].shape == (16, 778)
    assert loaded["J_regressor"].dtype == np.float64
    assert loaded["f"].dtype.kind == "i"
    np.testing.assert_allclose(loaded["weights"].sum(axis=1), 1.0)
    assert str(loaded["bs_style"]) == "lbs"


def test_legacy_scipy_module_path_loads(synthetic):
    # The released files were written by scipy < 1.8, which named its classes scipy.sparse.csc.
    path, written = synthetic
    data = path.read_bytes()
    assert data.count(b"scipy.sparse._csc\ncsc_matrix\n") == 1
    path.write_bytes(data.replace(b"scipy.sparse._csc\ncsc_matrix\n", b"scipy.sparse.csc\ncsc_matrix\n"))
    assert "scipy.sparse.csc csc_matrix" in _globals_named(path)
    np.testing.assert_array_equal(load_mano_pickle(path)["J_regressor"], written["J_regressor"])


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_python3_resaved_model_loads(synthetic, tmp_path, protocol):
    _, written = synthetic
    path = tmp_path / f"resaved_{protocol}.pkl"
    path.write_bytes(pickle.dumps(_dense_model(written), protocol=protocol))
    loaded = load_mano_pickle(path)
    for key, value in written.items():
        np.testing.assert_array_equal(loaded[key], value, err_msg=key)


def test_more_than_ten_shape_directions_are_kept(synthetic, tmp_path):
    _, written = synthetic
    model = _dense_model(written)
    model["shapedirs"] = np.concatenate([written["shapedirs"], written["shapedirs"]], axis=2)
    path = tmp_path / "wide.pkl"
    path.write_bytes(pickle.dumps(model, protocol=2))
    np.testing.assert_array_equal(load_mano_pickle(path)["shapedirs"], model["shapedirs"])


class _Payload:
    """Unpickles as ``function(*args)``."""

    def __init__(self, function: object, *args: object) -> None:
        self.function = function
        self.args = args

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        return self.function, self.args


def _malicious_payloads(marker: Path) -> dict[str, _Payload]:
    create = f"open({str(marker)!r}, 'w').close()"
    return {
        "system": _Payload(os.system, f"touch '{marker}'"),
        "popen": _Payload(subprocess.Popen, ["touch", str(marker)]),
        "eval": _Payload(builtins.eval, create),
        "exec": _Payload(builtins.exec, create),
    }


@pytest.mark.parametrize("payload", ["system", "popen", "eval"])
def test_code_execution_is_refused(synthetic, tmp_path, payload):
    _, written = synthetic
    marker = tmp_path / "pwned"
    clean, evil = tmp_path / "clean.pkl", tmp_path / "evil.pkl"
    model = _dense_model(written)
    clean.write_bytes(pickle.dumps(model, protocol=2))
    model["hands_mean"] = _malicious_payloads(marker)[payload]
    evil.write_bytes(pickle.dumps(model, protocol=2))
    # The name the file carries: posix.system (nt.system on Windows), __builtin__.eval, and subprocess.Popen
    # as Python 3's fix_imports writes it for Python 2, commands.Popen.
    (carried,) = _globals_named(evil) - _globals_named(clean)
    assert carried.split()[1] in {"system", "Popen", "eval"}
    with pytest.raises(ManoPickleError, match="refusing") as excinfo:
        load_mano_pickle(evil)
    assert f"global {carried.replace(' ', '.')}:" in str(excinfo.value)
    assert str(evil) in str(excinfo.value)
    assert not marker.exists()


def test_builtins_spelling_is_refused_at_protocol_4(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"v_template": _malicious_payloads(marker)["exec"]}, protocol=4))
    with pytest.raises(ManoPickleError, match=r"global builtins\.exec:"):
        load_mano_pickle(path)
    assert not marker.exists()


def test_codecs_encode_only_decodes_latin1(tmp_path):
    # Python 3 writes bytes at protocol 2 as _codecs.encode(text, 'latin1'); no other codec is let through.
    path = tmp_path / "codec.pkl"
    path.write_bytes(
        pickle.PROTO + b"\x02" + pickle.GLOBAL + b"_codecs\nencode\nX\x05\x00\x00\x00eJwDAX\x06\x00\x00\x00base64\x86R."
    )
    with pytest.raises(ManoPickleError, match="base64"):
        load_mano_pickle(path)


def test_missing_file_is_named(tmp_path):
    path = tmp_path / "absent" / "MANO_RIGHT.pkl"
    with pytest.raises(ManoPickleError, match="no such file") as excinfo:
        load_mano_pickle(path)
    assert str(path) in str(excinfo.value)


@pytest.mark.parametrize("content", [b"", b"MANO hand model, version 1.2\n", b"\x80\x02}q\x00(U\x0a"])
def test_non_pickle_is_named(tmp_path, content):
    path = tmp_path / "MANO_RIGHT.pkl"
    path.write_bytes(content)
    with pytest.raises(ManoPickleError, match="not a readable MANO pickle") as excinfo:
        load_mano_pickle(path)
    assert str(path) in str(excinfo.value)


def test_truncated_model_is_refused(synthetic):
    path, _ = synthetic
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ManoPickleError, match="not a readable MANO pickle"):
        load_mano_pickle(path)


def test_missing_key_is_named(synthetic, tmp_path):
    _, written = synthetic
    model = _dense_model(written)
    del model["v_template"]
    path = tmp_path / "no_template.pkl"
    path.write_bytes(pickle.dumps(model, protocol=2))
    with pytest.raises(ManoPickleError, match="missing v_template") as excinfo:
        load_mano_pickle(path)
    assert str(path) in str(excinfo.value)


def test_wrong_shape_is_named(synthetic, tmp_path):
    _, written = synthetic
    model = _dense_model(written)
    model["posedirs"] = written["posedirs"][:, :, :90]
    path = tmp_path / "short_posedirs.pkl"
    path.write_bytes(pickle.dumps(model, protocol=2))
    with pytest.raises(ManoPickleError, match=r"'posedirs' has shape \(778, 3, 90\), expected \(778, 3, 135\)"):
        load_mano_pickle(path)


def test_non_dict_pickle_is_refused(tmp_path):
    path = tmp_path / "list.pkl"
    path.write_bytes(pickle.dumps([np.zeros(3)], protocol=2))
    with pytest.raises(ManoPickleError, match="holds a list"):
        load_mano_pickle(path)


def test_too_few_shape_directions_are_refused(synthetic, tmp_path):
    _, written = synthetic
    model = _dense_model(written)
    model["shapedirs"] = written["shapedirs"][:, :, :8]
    path = tmp_path / "narrow.pkl"
    path.write_bytes(pickle.dumps(model, protocol=2))
    with pytest.raises(ManoPickleError, match="'shapedirs' has 8 directions, fewer than 10"):
        load_mano_pickle(path)


def test_the_hand_model_loader_reads_a_mano_pickle_whatever_the_suffix_case(synthetic, tmp_path):
    path, _ = synthetic
    upper = tmp_path / "MANO_RIGHT_COPY.PKL"  # as copied from some Windows drives
    upper.write_bytes(path.read_bytes())
    model = HandModel.load(upper)
    assert model.hand == "right" and len(model.vertices) == 778 and model.source.endswith("MANO_RIGHT_COPY.PKL")
