import json

from training.export.export_model import export_iknet
from training.export.metadata import read_metadata
from training.losses.iknet_losses import IKLossWeights
from training.models.iknet import IKNetConfig
from training.runs.lineage import flat_lineage
from training.runs.loop import LoopConfig, train
from training.train_iknet import IKNetTask

TINY = IKNetConfig(width=64, depth=2)
SHARED = {"augment": {"blur": 0.2}, "backgrounds": {"city.exr": "CC0"}}


def tiny_loop(steps):
    return LoopConfig(steps=steps, batch_size=16, learning_rate=1e-3, warmup_steps=2, log_every=5, checkpoint_every=5)


def test_a_chain_of_sources_becomes_a_list_of_ancestors_with_only_their_differences():
    first = {**SHARED, "images": 100}
    second = {
        **SHARED,
        "images": 200,
        "negative_fraction": 0.1,
        "initialised_from": {"checkpoint": "run1/checkpoint.pt", "step": 50, "data": first},
    }
    final = {
        **SHARED,
        "images": 200,
        "negative_fraction": 0.1,
        "initialised_from": {"checkpoint": "run2/checkpoint.pt", "step": 70, "data": second},
    }

    flat = flat_lineage(final)

    assert {key: value for key, value in flat.items() if key != "initialised_from"} == {
        **SHARED,
        "images": 200,
        "negative_fraction": 0.1,
    }
    assert flat["initialised_from"] == [
        {"checkpoint": "run2/checkpoint.pt", "step": 70, "data_differences": {}},
        {
            "checkpoint": "run1/checkpoint.pt",
            "step": 50,
            "data_differences": {"images": 100, "negative_fraction": None},
        },
    ]
    assert flat_lineage(flat) == flat
    assert flat_lineage(first) == first


def test_an_ancestor_whose_optimiser_state_was_carried_says_so_once_flat_and_stays_so():
    first = {**SHARED, "images": 100}
    final = {
        **SHARED,
        "images": 200,
        "initialised_from": {"checkpoint": "run1/checkpoint.pt", "step": 50, "data": first, "optimizer_carried": True},
    }

    flat = flat_lineage(final)

    assert flat["initialised_from"] == [
        {"checkpoint": "run1/checkpoint.pt", "step": 50, "data_differences": {"images": 100}, "optimizer_carried": True}
    ]
    exported = {"checkpoint": "detnet.onnx", "step": 10, "data": flat}
    assert flat_lineage({**final, "initialised_from": exported})["initialised_from"][1] == flat["initialised_from"][0]


def test_ancestors_already_listed_by_an_exported_source_are_restated_against_the_final_data():
    exported = {
        **SHARED,
        "images": 200,
        "initialised_from": [
            {"checkpoint": "run2/checkpoint.pt", "step": 70, "data_differences": {}},
            {"checkpoint": "run1/checkpoint.pt", "step": 50, "data_differences": {"images": 100}},
        ],
    }
    final = {
        **SHARED,
        "images": 300,
        "initialised_from": {"checkpoint": "detnet.onnx", "step": 90, "data": exported},
    }

    assert flat_lineage(final)["initialised_from"] == [
        {"checkpoint": "detnet.onnx", "step": 90, "data_differences": {"images": 200}},
        {"checkpoint": "run2/checkpoint.pt", "step": 70, "data_differences": {"images": 200}},
        {"checkpoint": "run1/checkpoint.pt", "step": 50, "data_differences": {"images": 100}},
    ]


def test_an_exported_fine_tune_of_a_fine_tune_names_both_ancestors_once(tmp_path):
    train(IKNetTask(TINY), tiny_loop(10), tmp_path / "source", progress=False)
    tuned_weights = IKLossWeights(position=2.0)
    for source, run in (("source", "tuned"), ("tuned", "retuned")):
        task = IKNetTask(TINY, loss_weights=tuned_weights)
        train(task, tiny_loop(5), tmp_path / run, progress=False, init_from=tmp_path / source / "checkpoint.pt")
    out = tmp_path / "iknet.onnx"
    export_iknet(tmp_path / "retuned" / "checkpoint.pt", out)

    data = json.loads(read_metadata(out)["training_data"])

    assert data["loss_weights"]["position"] == 2.0
    assert [(a["checkpoint"], a["step"]) for a in data["initialised_from"]] == [
        ("tuned/checkpoint.pt", 5),
        ("source/checkpoint.pt", 10),
    ]
    assert data["initialised_from"][0]["data_differences"] == {}
    assert data["initialised_from"][1]["data_differences"] == {
        "loss_weights": {"rotation": 1.0, "unit_norm": 0.1, "position": 1.0}
    }
