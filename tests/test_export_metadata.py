import json

import numpy as np
import onnx
import onnxruntime
import pytest
from onnx import TensorProto, helper, numpy_helper

from addon.core.assets import DETNET_MODEL, asset_path
from training.export.metadata import (
    local_name,
    main,
    names_local_path,
    path_free_metadata,
    read_metadata,
    restamp,
    training_data,
    without_local_paths,
)

SHIPPED = sorted(path.name for path in asset_path(DETNET_MODEL).parent.glob("*.onnx"))
"""Every model file shipped in ``assets/models``."""
LOCAL_ROOTS = ("/work", "/tmp", "/home", "/root")


def test_an_absolute_path_keeps_its_name_and_a_checkpoint_its_run_folder():
    assert local_name("/work/data/train224") == "train224"
    assert local_name("/home/ann/renders/train/") == "train"
    assert local_name("/work/runs/iknet_v4/checkpoint.pt") == "iknet_v4/checkpoint.pt"
    assert local_name("/work/runs/iknet_v3_step3000.pt") == "iknet_v3_step3000.pt"
    assert local_name("~/handmocap-data/backgrounds") == "backgrounds"
    assert local_name("C:\\Users\\ann\\runs\\mp2\\checkpoint.pt") == "mp2/checkpoint.pt"


def test_paths_leave_a_description_wherever_they_are_and_nothing_else_changes():
    description = {
        "dirs": [{"path": "/work/data/train224", "seed": 10}, {"path": "renders/test", "seed": 1}],
        "posdata": {"files": [{"path": "/tmp/p/posdata.npz", "data_dirs": ["~/data/train"], "samples": 4}]},
        "checkpoint": "/home/ann/models/detnet.onnx (sha256 0123456789ab…, training commit abc)",
        "licences": {"renders": "Blender's Cycles (datafiles/studiolights/world), CC0; see assets/CREDITS.md"},
        "prose": "x / 255 - 0.5, U(18.0, 70.0) years, https://polyhaven.com/a/courtyard",
        "images": 2240,
    }
    cleaned = without_local_paths(description)
    assert cleaned == {
        **description,
        "dirs": [{"path": "train224", "seed": 10}, {"path": "renders/test", "seed": 1}],
        "posdata": {"files": [{"path": "posdata.npz", "data_dirs": ["train"], "samples": 4}]},
        "checkpoint": "detnet.onnx (sha256 0123456789ab…, training commit abc)",
    }
    text = json.dumps(cleaned)
    assert not names_local_path(json.dumps(cleaned["dirs"])) and not any(root in text for root in LOCAL_ROOTS)
    assert without_local_paths(cleaned) == cleaned


def test_training_data_flattens_the_lineage_and_names_checkpoints_by_run():
    source = {"images": 100, "dirs": [{"path": "/work/data/a"}]}
    data = {
        "images": 200,
        "dirs": [{"path": "/work/data/a"}],
        "initialised_from": {"checkpoint": "/work/runs/first/checkpoint.pt", "step": 50, "data": source},
    }
    assert json.loads(training_data(data)) == {
        "images": 200,
        "dirs": [{"path": "a"}],
        "initialised_from": [{"checkpoint": "first/checkpoint.pt", "step": 50, "data_differences": {"images": 100}}],
    }


def test_metadata_without_paths_is_kept_character_for_character():
    metadata = {
        "handmocap.model": "iknet",
        "input.features": "float32 [N,84,3] [X, D, X_ref, D_ref]: normalised joints",
        "training_data": json.dumps({"b": 1, "a": "/work/data/x"}),
        "source": '{"wheel": "mediapipe.whl",  "member": "mediapipe/modules/palm.tflite"}',
    }
    cleaned = path_free_metadata(metadata)
    assert list(cleaned) == list(metadata)
    assert cleaned["training_data"] == '{"a": "x", "b": 1}'
    assert {key: cleaned[key] for key in ("handmocap.model", "input.features", "source")} == {
        key: metadata[key] for key in ("handmocap.model", "input.features", "source")
    }


def tiny_model(path, metadata):
    """A one-node ONNX file, ``y = x + w`` with a (3,) float initialiser, carrying ``metadata``."""
    weight = numpy_helper.from_array(np.array([0.25, -1.5, 3.0], np.float32), "w")
    graph = helper.make_graph(
        [helper.make_node("Add", ["x", "w"], ["y"])],
        "tiny",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", 3])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["N", 3])],
        [weight],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 9
    helper.set_model_props(model, metadata)
    onnx.save_model(model, path)


def run(path, batch):
    return onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, {"x": batch})[0]


def test_restamp_rewrites_the_metadata_and_leaves_the_graph_byte_for_byte(tmp_path):
    path = tmp_path / "tiny.onnx"
    tiny_model(path, {"handmocap.model": "tiny", "training_data": '{"path": "/work/data/x"}'})
    graph = onnx.load(path).graph.SerializeToString()
    batch = np.random.default_rng(0).normal(size=(4, 3)).astype(np.float32)
    before = run(path, batch)

    restamp(path, {"handmocap.model": "tiny", "training_data": '{"path": "x"}', "licence": "CC0"})

    assert read_metadata(path) == {"handmocap.model": "tiny", "training_data": '{"path": "x"}', "licence": "CC0"}
    assert onnx.load(path).graph.SerializeToString() == graph
    assert np.array_equal(run(path, batch), before)
    assert [entry.name for entry in tmp_path.iterdir()] == ["tiny.onnx"]


def test_the_command_restamps_only_files_that_name_a_local_path(tmp_path):
    dirty, clean = tmp_path / "dirty.onnx", tmp_path / "clean.onnx"
    tiny_model(dirty, {"training_data": json.dumps({"dirs": [{"path": "/home/ann/renders"}]})})
    tiny_model(clean, {"training_data": json.dumps({"dirs": [{"path": "renders"}]})})
    clean_bytes = clean.read_bytes()

    main([str(dirty), str(clean)])

    assert json.loads(read_metadata(dirty)["training_data"]) == {"dirs": [{"path": "renders"}]}
    assert clean.read_bytes() == clean_bytes
    with pytest.raises(SystemExit):
        main([str(tmp_path / "missing.onnx")])


@pytest.mark.parametrize("name", SHIPPED)
def test_no_shipped_model_names_a_local_path_in_its_metadata(name):
    metadata = read_metadata(asset_path(f"models/{name}"))
    assert metadata
    for key, value in metadata.items():
        assert not names_local_path(value), f"{name}: {key} names a local path"
        assert not any(root in value for root in LOCAL_ROOTS), f"{name}: {key} names a local folder"
