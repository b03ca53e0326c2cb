import csv
import dataclasses
import logging
import os
from pathlib import Path

import numpy as np
import onnxruntime
import pytest
import torch

from addon import cli
from addon.core import kinematics, rotations
from addon.core.assets import DETNET_MODEL, asset_path
from addon.core.model_contract import IKNET_CONTRACT, ModelContractError, check_contract
from training.export.export_model import export_iknet
from training.export.export_model import main as export_main
from training.export.metadata import read_metadata
from training.models.iknet import IKNet, IKNetConfig
from training.runs import loop
from training.runs.loop import LoopConfig, load_checkpoint, train
from training.runs.run_dirs import outside_repository
from training.train_detnet import main as cli_train_detnet
from training.train_iknet import IKNetTask
from training.train_iknet import main as cli_train_iknet

TINY = IKNetConfig(width=64, depth=2)
TINY_PLAIN = IKNetConfig(width=64, depth=2, residual=False)
"""Without the swing-solution residual the untrained loss is far from its floor, so learning shows in 60 steps."""


def tiny_loop(steps):
    return LoopConfig(steps=steps, batch_size=64, learning_rate=3e-3, warmup_steps=5, log_every=5, checkpoint_every=10)


def read_losses(run_dir):
    with (run_dir / "losses.csv").open() as file:
        return [{key: float(value) for key, value in row.items()} for row in csv.DictReader(file)]


def test_output_follows_a_global_rotation_of_the_input():
    torch.manual_seed(0)
    model = IKNet(TINY).eval()
    task = IKNetTask(TINY)
    poses = task.sampler.sample(np.random.default_rng(0), 16)
    turn = rotations.normalize(np.array([0.3, -0.5, 0.8, 0.1]))
    features = kinematics.iknet_input(poses.joints, poses.rest_joints)
    turned = kinematics.iknet_input(rotations.rotate(turn, poses.joints), poses.rest_joints)
    with torch.no_grad():
        quat = model(torch.tensor(features, dtype=torch.float32)).numpy()
        quat_turned = model(torch.tensor(turned, dtype=torch.float32)).numpy()
    assert quat.shape == (16, 21, 4)
    assert np.allclose(np.linalg.norm(quat, axis=-1), 1.0, atol=1e-5)
    expected = rotations.multiply(turn, quat)
    assert np.degrees(rotations.angle_between(quat_turned, expected)).max() < 0.05


def held_out_loss(task, model):
    batch = task.batch(np.random.default_rng(12345), 256)
    with torch.no_grad():
        return float(task.losses(model.eval(), batch)["total"])


def test_tiny_training_lowers_the_loss_and_resumes(tmp_path):
    task = IKNetTask(TINY_PLAIN)
    torch.manual_seed(0)
    before = held_out_loss(task, task.build_model())
    first = train(task, tiny_loop(60), tmp_path, progress=False)
    rows = read_losses(tmp_path)
    assert first.step == 60 and len(rows) == 12
    assert held_out_loss(task, first.model) < 0.5 * before
    assert (tmp_path / "losses.png").stat().st_size > 1000

    resumed = train(task, tiny_loop(80), tmp_path, progress=False)
    assert resumed.step == 80 and load_checkpoint(tmp_path / "checkpoint.pt")["step"] == 80
    assert [r["step"] for r in read_losses(tmp_path)] == [5.0 * k for k in range(1, 17)]

    with pytest.raises(ValueError, match="'width' was 64, now 32"):
        train(IKNetTask(IKNetConfig(width=32, depth=2, residual=False)), tiny_loop(90), tmp_path, progress=False)


@pytest.mark.parametrize("native", [False, True])
def test_bf16_autocast_is_warned_of_only_where_the_cpu_would_emulate_it(tmp_path, monkeypatch, caplog, native):
    monkeypatch.setattr(loop, "bf16_is_native", lambda: native)
    with caplog.at_level(logging.WARNING, logger="training.runs.loop"):
        train(IKNetTask(TINY), dataclasses.replace(tiny_loop(1), bf16=True), tmp_path, progress=False)
    assert ("without native bfloat16" in caplog.text) != native


class BatchRecordingTask(IKNetTask):
    """The real IKNet task, remembering the first input value of every batch it hands the loop."""

    def __init__(self, config):
        super().__init__(config)
        self.batches = []

    def batch(self, generator, batch_size):
        batch = super().batch(generator, batch_size)
        self.batches.append(batch["features"][0, 0, 0].item())
        return batch


def test_a_run_from_another_runs_weights_draws_the_batches_after_its_sources(tmp_path):
    straight = BatchRecordingTask(TINY)
    train(straight, tiny_loop(30), tmp_path / "straight", progress=False)
    source = BatchRecordingTask(TINY)
    train(source, tiny_loop(10), tmp_path / "source", progress=False)
    assert source.batches == straight.batches[:10]

    tuned = BatchRecordingTask(TINY)
    train(tuned, tiny_loop(15), tmp_path / "tuned", progress=False, init_from=tmp_path / "source" / "checkpoint.pt")
    assert tuned.batches == straight.batches[10:25]
    resumed = BatchRecordingTask(TINY)
    train(resumed, tiny_loop(20), tmp_path / "tuned", progress=False)
    assert resumed.batches == straight.batches[25:30]
    assert load_checkpoint(tmp_path / "tuned" / "checkpoint.pt")["first_batch"] == 10


def test_a_run_from_another_can_carry_its_optimiser_moments_under_its_own_schedule(tmp_path):
    train(IKNetTask(TINY), tiny_loop(10), tmp_path / "source", progress=False)
    source = load_checkpoint(tmp_path / "source" / "checkpoint.pt")
    tuned_loop = dataclasses.replace(tiny_loop(5), learning_rate=2e-4, warmup_steps=2, weight_decay=0.0)
    init_from = tmp_path / "source" / "checkpoint.pt"
    for run, carry in (("fresh", False), ("carried", True)):
        train(IKNetTask(TINY), tuned_loop, tmp_path / run, progress=False, init_from=init_from, carry_optimizer=carry)
    fresh, carried = (load_checkpoint(tmp_path / run / "checkpoint.pt")["optimizer"] for run in ("fresh", "carried"))

    steps = [float(state["step"]) for state in carried["state"].values()]
    assert steps == [15.0] * len(source["optimizer"]["state"])  # Adam's bias correction goes on from the source's
    assert {float(state["step"]) for state in fresh["state"].values()} == {5.0}
    group = carried["param_groups"][0]
    assert (group["initial_lr"], group["weight_decay"]) == (2e-4, 0.0)
    assert group["lr"] == pytest.approx(2e-4 * 0.01)  # the end of this run's own cosine
    data = load_checkpoint(tmp_path / "carried" / "checkpoint.pt")["data"]
    assert data["initialised_from"]["optimizer_carried"] is True
    assert "optimizer_carried" not in load_checkpoint(tmp_path / "fresh" / "checkpoint.pt")["data"]["initialised_from"]


def group_settings(optimizer):
    """Every parameter group's hyperparameters (all but its parameters)."""
    return [{key: value for key, value in group.items() if key != "params"} for group in optimizer.param_groups]


def test_the_first_step_after_carrying_runs_at_this_runs_learning_rate(tmp_path):
    train(IKNetTask(TINY), tiny_loop(10), tmp_path / "source", progress=False)  # ends at 1% of 3e-3
    config = dataclasses.replace(tiny_loop(5), learning_rate=2e-4, weight_decay=0.0)
    model = IKNet(TINY)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: loop._learning_rate_factor(step, config))
    before = group_settings(optimizer)

    loop._carry_optimizer(optimizer, load_checkpoint(tmp_path / "source" / "checkpoint.pt"), tmp_path)

    assert group_settings(optimizer) == before
    assert optimizer.param_groups[0]["lr"] == pytest.approx(2e-4 / 5)  # the first warm-up step's
    assert {float(state["step"]) for state in optimizer.state.values()} == {10.0}


def test_carrying_the_optimiser_needs_a_source_checkpoint_that_has_one(tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli_train_iknet(["--run-dir", str(tmp_path / "run"), "--carry-optimizer", "--steps", "1"])
    assert "--carry-optimizer needs --init-from a run's checkpoint.pt (got None)" in capsys.readouterr().err
    shipped = asset_path(DETNET_MODEL)
    with pytest.raises(SystemExit):
        cli_train_detnet(["--run-dir", str(tmp_path / "run"), "--init-from", str(shipped), "--carry-optimizer"])
    assert f"--carry-optimizer needs --init-from a run's checkpoint.pt (got {shipped})" in capsys.readouterr().err

    train(IKNetTask(TINY), tiny_loop(5), tmp_path / "source", progress=False)
    weights_only = tmp_path / "weights_only.pt"
    checkpoint = load_checkpoint(tmp_path / "source" / "checkpoint.pt")
    del checkpoint["optimizer"]
    torch.save(checkpoint, weights_only)
    with pytest.raises(ValueError, match=r"weights_only\.pt: holds no optimiser state to carry"):
        train(
            IKNetTask(TINY),
            tiny_loop(5),
            tmp_path / "run",
            progress=False,
            init_from=weights_only,
            carry_optimizer=True,
        )


def same_weights(one, other):
    return all(torch.equal(one.state_dict()[name], other.state_dict()[name]) for name in one.state_dict())


class BuilderRecordingTask(IKNetTask):
    """The real IKNet task; each batch carries the id of the process that built it, which ``losses`` records."""

    def __init__(self, config):
        super().__init__(config)
        self.builders = set()

    def batch(self, generator, batch_size):
        return {**super().batch(generator, batch_size), "built_by": torch.tensor(os.getpid())}

    def losses(self, model, batch):
        self.builders.add(int(batch["built_by"]))
        return super().losses(model, batch)


def test_loader_workers_build_the_same_batches_so_a_run_trains_the_same_weights(tmp_path):
    tasks = {count: BuilderRecordingTask(TINY) for count in (0, 2)}
    alone, workers = (
        train(tasks[count], tiny_loop(12), tmp_path / f"workers{count}", progress=False, loader_workers=count)
        for count in (0, 2)
    )
    assert tasks[0].builders == {os.getpid()}
    assert len(tasks[2].builders) == 2 and os.getpid() not in tasks[2].builders
    assert same_weights(alone.model, workers.model)
    assert read_losses(tmp_path / "workers2") == read_losses(tmp_path / "workers0")

    resumed = {}
    for count in (0, 1):  # the batches after the checkpoint's step, whoever builds them
        train(IKNetTask(TINY), tiny_loop(6), tmp_path / f"resumed{count}", progress=False)
        resumed[count] = train(
            IKNetTask(TINY), tiny_loop(12), tmp_path / f"resumed{count}", progress=False, loader_workers=count
        )
    assert resumed[1].step == 12 and same_weights(resumed[0].model, resumed[1].model)
    assert not same_weights(resumed[0].model, alone.model)  # a resume that stretches the schedule trains otherwise


def test_a_device_this_machine_lacks_is_refused_before_the_run_starts(tmp_path, capsys):
    missing = f"cuda:{torch.cuda.device_count()}"
    with pytest.raises(ValueError, match=rf"device '{missing}': this machine has \d+ CUDA device\(s\)"):
        train(IKNetTask(TINY), tiny_loop(1), tmp_path / "run", progress=False, device=missing)
    assert not (tmp_path / "run").exists()
    for device, problem in (("gpu", "not a torch device name"), ("meta", "training runs on 'cpu' or 'cuda[:N]'")):
        with pytest.raises(SystemExit):
            cli_train_iknet(["--run-dir", str(tmp_path / "run"), "--device", device, "--steps", "1"])
        assert f"device '{device}': {problem}" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli_train_iknet(["--run-dir", str(tmp_path / "run"), "--loader-workers", "-1", "--steps", "1"])
    assert "--loader-workers must be 0 or more (got -1)" in capsys.readouterr().err


def test_a_resume_keeps_the_data_and_loss_settings_and_errors_are_one_line(tmp_path, capsys):
    run = tmp_path / "run"
    train(IKNetTask(TINY), tiny_loop(2), run, progress=False)
    heavier = IKNetTask(TINY, loss_weights=dataclasses.replace(IKNetTask(TINY).loss_weights, position=7.0))
    with pytest.raises(ValueError, match="data setting 'loss_weights' was"):
        train(heavier, tiny_loop(4), run, progress=False)
    assert load_checkpoint(run / "checkpoint.pt")["step"] == 2
    with pytest.raises(SystemExit):
        cli_train_detnet(["--run-dir", str(tmp_path / "f"), "--init-from", str(run / "checkpoint.pt"), "--steps", "1"])
    assert f"{run / 'checkpoint.pt'}: holds a iknet run, not a detnet one" in capsys.readouterr().err

    small = ["--width", "64", "--steps", "1", "--batch-size", "2", "--no-progress"]
    cli_train_iknet(["--run-dir", str(tmp_path / "cli"), *small])
    (tmp_path / "garbage.pt").write_bytes(b"not a checkpoint")
    cases = [
        (
            ["--run-dir", str(tmp_path / "cli"), *small, "--steps", "2", "--batch-size", "3"],
            "'batch_size' was 2, now 3",
        ),
        (["--run-dir", str(tmp_path / "a"), "--init-from", str(tmp_path / "garbage.pt")], "not a readable checkpoint"),
        (["--run-dir", str(tmp_path / "b"), "--init-from", str(tmp_path / "none.pt")], "none.pt: no such checkpoint"),
        (["--run-dir", str(tmp_path / "c"), "--steps", "0"], "LoopConfig.steps is 0; it must be at least 1"),
        (["--run-dir", str(tmp_path / "d"), "--log-every", "0"], "LoopConfig.log_every is 0"),
        (["--run-dir", str(tmp_path / "e"), "--learning-rate", "nan"], "LoopConfig.learning_rate is nan"),
        (["--run-dir", str(tmp_path / "g"), "--grad-clip", "0"], "grad_clip is 0.0; it must be a finite number above"),
    ]
    for argv, message in cases:
        with pytest.raises(SystemExit):
            cli_train_iknet([*argv, "--no-progress"])
        error = capsys.readouterr().err
        assert message in error and "Traceback" not in error
    assert sorted(path.name for path in tmp_path.iterdir()) == ["cli", "garbage.pt", "run"]  # none for refused runs


def test_run_folders_stay_outside_the_repository(tmp_path):
    assert outside_repository(tmp_path) == tmp_path.resolve()
    with pytest.raises(ValueError, match="inside the repository"):
        outside_repository(Path(__file__).parent / "runs")


def test_export_parity_contract_and_info(tmp_path, capsys):
    train(IKNetTask(TINY), tiny_loop(10), tmp_path / "run", progress=False)
    out = tmp_path / "iknet.onnx"
    error = export_iknet(tmp_path / "run" / "checkpoint.pt", out)
    assert error <= 1e-4
    metadata = read_metadata(out)
    check_contract(metadata, IKNET_CONTRACT, str(out))
    assert metadata["training_commit"] and "pose sampler" in metadata["training_data"]

    session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["features"]
    batch = np.random.default_rng(0).normal(size=(5, 84, 3)).astype(np.float32)
    assert session.run(None, {"features": batch})[0].shape == (5, 21, 4)

    assert cli.main(["info", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "handmocap.model" in printed and "iknet" in printed and "output quat_global" in printed

    wrong = dict(metadata, **{"handedness": "left"})
    with pytest.raises(ModelContractError, match="'handedness' is 'left'"):
        check_contract(wrong, IKNET_CONTRACT, str(out))


def test_export_errors_name_the_file_and_the_problem(tmp_path, capsys):
    train(IKNetTask(TINY), tiny_loop(1), tmp_path / "run", progress=False)
    checkpoint = tmp_path / "run" / "checkpoint.pt"
    (tmp_path / "folder.onnx").mkdir()
    (tmp_path / "other.json").write_text('{"a": 1}')
    out = ["--out", str(tmp_path / "x.onnx")]
    other = ["--evaluation", str(tmp_path / "other.json")]
    cases = [
        (["detnet", "--checkpoint", str(checkpoint), *out], "checkpoint.pt: holds a iknet run, not a detnet one"),
        (["iknet", "--checkpoint", str(tmp_path / "none.pt"), *out], "none.pt: no such checkpoint"),
        (["iknet", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "folder.onnx")], "is a folder"),
        (
            ["iknet", "--checkpoint", str(checkpoint), *out, "--evaluation", str(tmp_path / "other.json")],
            "not the JSON",
        ),
        (["detnet", "--untrained", "--variant", "bogus", *out], "unknown DetNet variant 'bogus'"),
        (["detnet", "--untrained", *out, *other], "takes no --evaluation"),
    ]
    for argv, message in cases:
        with pytest.raises(SystemExit):
            export_main(argv)
        error = capsys.readouterr().err
        assert message in error and "Traceback" not in error
    assert not (tmp_path / "x.onnx").exists()
