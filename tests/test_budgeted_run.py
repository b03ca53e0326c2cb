import csv
import json

import pytest

from tests.test_evaluate_detnet import hand_in_camera, write_backgrounds, write_render
from training.budgeted_run import Calibration, affordable_steps, main, seconds_per_step
from training.runs.loop import load_checkpoint

TOY_RUN = ["--variant", "lite", "--batch-size", "2", "--warmup-steps", "2", "--log-every", "1", "--no-progress"]


def test_a_step_is_the_mean_gap_after_the_first_quarter():
    # Eight step starts: a slow first gap (caches, workers), then 0.5 s a step from the third start on.
    starts = [0.0, 3.0, 3.4, 3.9, 4.4, 4.9, 5.4, 5.9]
    assert seconds_per_step(starts) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="at least 4 steps"):
        seconds_per_step([0.0, 1.0, 2.0])


def test_the_budget_pays_for_steps_and_their_checkpoints():
    calibration = Calibration(steps=200, seconds_per_step=0.1, seconds_per_checkpoint=5.0, seconds=30.0)
    # 0.1 s a step and 5 s a checkpoint every 50 steps: 0.2 s a step; 95 % of 1,000 s buys 4,750 steps.
    assert affordable_steps(1000.0, calibration, checkpoint_every=50, margin=0.05) == 4750
    assert affordable_steps(-3.0, calibration, checkpoint_every=50, margin=0.0) == 0


def test_a_budgeted_run_trains_exports_and_evaluates_then_resumes_to_its_length(tmp_path, one_thread):
    renders = write_render(tmp_path / "test", [hand_in_camera(seed) for seed in range(3)], hidden="thumb_tip")
    backgrounds = write_backgrounds(tmp_path / "backgrounds")
    run, out = tmp_path / "run", tmp_path / "out"
    test = ["--test-dir", str(renders), "--test-backgrounds", str(backgrounds)]
    budget = ["--seconds", "8", "--calibration-steps", "4"]
    main([*budget, "--out", str(out), *test, "--", "--run-dir", str(run), *TOY_RUN])

    summary = json.loads((out / "summary.json").read_text())
    checkpoint = load_checkpoint(run / "checkpoint.pt")
    assert not summary["resumed"] and summary["calibration"]["steps"] == 4
    assert summary["steps"] == checkpoint["step"] == checkpoint["loop_config"]["steps"] > 2
    assert summary["seconds_left_after_calibration"] < 8.0
    assert summary["export_parity"] < 1e-2 and len(summary["onnx_sha256"]) == 64
    assert summary["metrics"]["2d"]["all"]["joints"] == 3 * 21
    evaluation = json.loads((out / "evaluation" / "metrics.json").read_text())
    assert evaluation["settings"]["onnx_sha256"] == summary["onnx_sha256"]
    with (out / "losses.csv").open() as rows:
        assert float(list(csv.DictReader(rows))[-1]["step"]) == summary["steps"]

    again = tmp_path / "again"
    main(["--seconds", "1", "--out", str(again), "--", "--run-dir", str(run), *TOY_RUN])
    resumed = json.loads((again / "summary.json").read_text())
    assert resumed["resumed"] and "calibration" not in resumed and resumed["steps"] == summary["steps"]
    assert resumed["onnx_sha256"] == summary["onnx_sha256"]


def test_a_budget_too_small_for_the_warm_up_is_refused(tmp_path, one_thread):
    run = tmp_path / "run"
    with pytest.raises(SystemExit, match="warm-up steps"):
        budget = ["--seconds", "0", "--calibration-steps", "4"]
        main([*budget, "--out", str(tmp_path / "out"), "--", "--run-dir", str(run), *TOY_RUN])
    assert not run.exists()
    # What was measured before the refusal is kept: the summary is rewritten after each phase.
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["calibration"]["steps"] == 4 and summary["seconds_left_after_calibration"] < 0.0
    assert "steps" not in summary and summary["seconds"] > summary["calibration"]["seconds"]


def test_a_device_this_machine_lacks_is_refused_before_anything_runs(tmp_path, capsys):
    argv = ["--seconds", "9", "--out", str(tmp_path / "out"), "--", "--run-dir", str(tmp_path / "run"), *TOY_RUN]
    with pytest.raises(SystemExit):
        main([*argv, "--device", "cuda:7"])
    assert "device 'cuda:7': this machine has" in capsys.readouterr().err
    assert not (tmp_path / "out").exists() and not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--seconds", "9", "--out", "o"], "after --"),
        (["--seconds", "9", "--out", "o", "--", "--steps", "5"], "--steps is chosen"),
        (["--seconds", "9", "--out", "o", "--calibration-steps", "3", "--"], "at least 4"),
        (["--seconds", "9", "--out", "o", "--test-dir", "t", "--"], "--test-dir needs --test-backgrounds"),
        (["--seconds", "9", "--out", "o", "--test-dir", "t", "--test-backgrounds", "b", "--"], "t: no such folder"),
        (["--seconds", "9", "--out", "o", "--test-samples", "0", "--"], "--test-samples must be at least 1 (got 0)"),
    ],
)
def test_bad_arguments_are_named(argv, message, capsys):
    with pytest.raises(SystemExit):
        main(argv)
    assert message in capsys.readouterr().err
