"""``handmocap batch`` on Dask distributed: real clips on a loopback LocalCluster of worker processes, a corrupt
input, resuming from the reports, a worker killed mid-task; and the jobs and reports without a cluster."""

import importlib.util
import json
import logging
import os

import numpy as np
import pytest
from distributed import Client, LocalCluster

from addon import cli
from addon.batch import runner, worker
from addon.batch.jobs import BatchError, JobReport, collect_inputs, plan_jobs, source_hash
from addon.core.assets import TWO_HAND_CLIP, asset_path
from addon.core.capture_result import CaptureResult
from addon.inference.pipeline import CaptureSettings
from tests.media import synthetic_frames, write_image_folder, write_video

SIZE = (128, 96)  # with --crop full DetNet sees each whole frame: no tracker search, the fastest capture


def write_clips(folder, count=3, frames=8):
    """``count`` small valid videos and one corrupt file with a video suffix; returns (valid, corrupt)."""
    folder.mkdir()
    valid = [write_video(folder / f"take{i}.mp4", synthetic_frames(frames, SIZE, seed=i)) for i in range(count)]
    corrupt = folder / "broken.mp4"
    corrupt.write_bytes(np.random.default_rng(0).integers(0, 256, 20_000, dtype=np.uint8).tobytes())
    return valid, corrupt


def batch(inputs, out_dir, *options):
    return cli.main(["batch", *map(str, inputs), "--out-dir", str(out_dir), "--crop", "full", *options])


def stamps(paths):
    return {path.name: (path.stat().st_ino, path.stat().st_mtime_ns) for path in paths}


def test_batch_of_four_clips_one_corrupt_on_two_workers_then_a_rerun_skips_the_done_ones(tmp_path, capsys):
    valid, corrupt = write_clips(tmp_path / "in")
    out = tmp_path / "out"
    assert batch([tmp_path / "in"], out, "--workers", "2", "--fps", "20") == 1
    summary, progress = capsys.readouterr()
    assert "4 files" in summary and "on 2 Dask workers: 3 converted, 0 skipped, 1 failed" in summary
    assert f"failed: {corrupt}: not a readable video" in summary

    outputs = sorted(out.glob("*.npz"))
    assert [path.name for path in outputs] == ["take0.npz", "take1.npz", "take2.npz"]
    reports = ["broken.report.json", "take0.report.json", "take1.report.json", "take2.report.json"]
    assert sorted(path.name for path in out.iterdir()) == sorted(reports + [path.name for path in outputs])
    for clip, output in zip(valid, outputs, strict=True):
        result = CaptureResult.load(output)
        report = json.loads(output.with_name(output.stem + ".report.json").read_text())
        mean = result.confidence.mean(axis=1)
        assert report["status"] == "ok" and report["error"] == "" and report["input"] == str(clip)
        assert report["frames"] == result.num_frames == 8 and report["fps"] == result.fps == 20.0
        assert report["mean_confidence"] == pytest.approx(result.confidence.mean())
        lost = report["lost_track_frames"]
        assert lost == int(np.sum(mean < 0.3))
        warned = [warning for warning in report["warnings"] if "no hand found" in warning]
        assert [warning.startswith(f"{clip}: no hand found in {lost} of 8 frames") for warning in warned] == (
            [True] if lost else []
        )
        [line] = [line for line in progress.splitlines() if f"] {clip}: converted (8 frames" in line]
        assert line.endswith(f"; no hand found in {lost})") == bool(lost)
        assert report["source_hash"] == source_hash(clip) and report["settings"]["fps"] == 20.0
        assert report["seconds"] > 0.0 and report["worker"].startswith("tcp://127.0.0.1:")
    error = json.loads((out / "broken.report.json").read_text())
    assert error["status"] == "error" and error["frames"] == 0 and "not a readable video" in error["error"]
    assert not (out / "broken.npz").exists()

    done = [*outputs, *(out.glob("take*.report.json"))]
    before = stamps(done)
    assert batch([tmp_path / "in"], out, "--workers", "2", "--fps", "20") == 1
    assert "3 skipped, 1 failed" in capsys.readouterr().out
    assert stamps(done) == before  # neither the outputs nor their reports were rewritten


def crash_on_first_task(marker):
    """Runs on each worker: the first task started anywhere in the cluster kills its worker process."""

    original = worker.run_job

    def run_job(job, slots):
        try:
            os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))  # atomic: one winner in the cluster
        except FileExistsError:
            return original(job, slots)
        os._exit(1)

    worker.run_job = run_job


def test_a_worker_killed_mid_task_has_its_task_retried_elsewhere(tmp_path, capsys):
    valid, _ = write_clips(tmp_path / "in", count=3, frames=6)
    marker = tmp_path / "crashed"
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        client.run(crash_on_first_task, str(marker))
        before = set(client.scheduler_info()["workers"])
        assert batch(valid, tmp_path / "out", "--scheduler", cluster.scheduler_address) == 0
        assert marker.exists() and len(before - set(client.scheduler_info()["workers"])) == 1  # one worker died
    assert "3 converted, 0 skipped, 0 failed" in capsys.readouterr().out
    for clip in valid:
        assert CaptureResult.load(tmp_path / "out" / f"{clip.stem}.npz").num_frames == 6
        assert JobReport.load(tmp_path / "out" / f"{clip.stem}.report.json").ok


@pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs the bpy module")
def test_batch_writes_a_bvh_with_one_frame_per_captured_frame(tmp_path, capsys):
    clip = write_video(tmp_path / "take.mp4", synthetic_frames(6, SIZE, seed=3))
    assert batch([clip], tmp_path / "out", "--workers", "1", "--format", "bvh") == 0
    summary = capsys.readouterr().out
    assert "batch: 1 file in " in summary and " on 1 Dask worker: 1 converted" in summary
    text = (tmp_path / "out" / "take.bvh").read_text()
    assert text.startswith("HIERARCHY") and "Frames: 6" in text
    assert JobReport.load(tmp_path / "out" / "take.report.json").settings["format"] == "bvh"


def plan(inputs, out_dir, **options):
    return plan_jobs(inputs, out_dir, "npz", CaptureSettings(input=out_dir, crop="full", **options))


def test_a_job_is_redone_only_when_its_source_settings_or_output_change(tmp_path):
    clip = write_video(tmp_path / "take.mp4", synthetic_frames(6, SIZE, seed=4))
    (out := tmp_path / "out").mkdir()
    [job] = plan([clip], out)
    first = worker.run_job(job, {})
    assert not first.skipped and first.report.ok and first.report.frames == 6 and first.report.worker == ""
    assert worker.run_job(job, {}).skipped
    [faster] = plan([clip], out, threads=1)  # threads change the speed, not the result
    assert faster.settings_hash == job.settings_hash and worker.run_job(faster, {}).skipped

    [unsmoothed] = plan([clip], out, smooth=0.0)
    assert unsmoothed.settings_hash != job.settings_hash and not worker.run_job(unsmoothed, {}).skipped
    assert not worker.run_job(job, {}).skipped  # the report now records the unsmoothed settings
    write_video(clip, synthetic_frames(6, SIZE, seed=5))
    assert not worker.run_job(job, {}).skipped
    job.output.unlink()  # an output lost since its report was written is redone
    redone = worker.run_job(job, {})
    assert not redone.skipped and CaptureResult.load(job.output).num_frames == 6


def test_an_image_folder_hashes_its_images_only_and_folders_of_footage_expand(tmp_path):
    frames = synthetic_frames(3, SIZE)
    folder = write_image_folder(tmp_path / "shots" / "hand", frames)
    video = write_video(tmp_path / "shots" / "wave.mp4", frames)
    (tmp_path / "shots" / "notes.txt").write_text("not footage")
    assert collect_inputs([tmp_path / "shots"]) == [folder, video]
    assert collect_inputs([folder]) == [folder]

    digest = source_hash(folder)
    (folder / "notes.txt").write_text("ignored")
    (folder / "._frame0.png").write_bytes(b"\x00\x05\x16\x07 macOS metadata")
    (tmp_path / "shots" / "._wave.mp4").write_bytes(b"\x00\x05\x16\x07 macOS metadata")
    assert source_hash(folder) == digest
    assert collect_inputs([tmp_path / "shots"]) == [folder, video]
    write_image_folder(folder, [frames[1]], pattern="frame0.png")
    assert source_hash(folder) != digest

    with pytest.raises(BatchError, match="would both write"):
        plan([video, write_video(tmp_path / "wave.mp4", frames)], tmp_path)
    (tmp_path / "empty").mkdir()
    with pytest.raises(BatchError, match="holds no images"):
        collect_inputs([tmp_path / "empty"])
    [job] = plan([video], tmp_path)
    ok = worker.run_job(job, {}).report
    assert ok.matches(job, source_hash(video))
    assert not JobReport.failure(job, "boom", source_hash(video)).matches(job, source_hash(video))


def test_a_refused_batch_leaves_no_output_folder_and_a_file_is_no_output_folder(tmp_path, caplog):
    frames = synthetic_frames(2, SIZE)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    clashing = [write_video(tmp_path / "a" / "take.mp4", frames), write_video(tmp_path / "b" / "take.mp4", frames)]
    assert batch(clashing, tmp_path / "new" / "out") == 1
    assert "would both write" in caplog.text and not (tmp_path / "new").exists()
    assert batch(clashing, tmp_path / "new" / ".." / "out") == 1  # names tmp/out: "new" need not exist
    assert not (tmp_path / "new").exists() and not (tmp_path / "out").exists()
    (tmp_path / "taken").write_text("a file")
    for out_dir, message in (
        (tmp_path / "taken", "taken: is a file"),
        (tmp_path / "taken" / "out", "cannot be created"),
    ):
        caplog.clear()
        assert batch(clashing[:1], out_dir) == 1
        assert message in caplog.text
    assert (tmp_path / "taken").read_text() == "a file"


@pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="needs the bpy module")
def test_batch_with_both_hands_converts_the_two_hand_sample_into_an_fbx_of_both_rigs(tmp_path, capsys):
    sample = asset_path(TWO_HAND_CLIP)
    command = ["batch", str(sample), "--out-dir", str(tmp_path / "out"), "--hand", "both", "--format", "fbx"]
    assert cli.main([*command, "--workers", "1", "--crop-views", "1"]) == 0
    assert " on 1 Dask worker: 1 converted" in capsys.readouterr().out
    data = (tmp_path / "out" / "hands.fbx").read_bytes()
    assert data.startswith(b"Kaydara FBX Binary") and b"HandRig.R" in data and b"HandRig.L" in data
    report = JobReport.load(tmp_path / "out" / "hands.report.json")
    assert report.ok and report.hand == "right,left" and report.frames == 105
    assert report.settings["hand"] == "both" and report.absent_frames["left"] >= 20 > report.absent_frames["right"]


@pytest.fixture
def dask_logger_levels():
    """Dask's and tornado's loggers at the levels importing distributed gives them (its ``logging`` defaults; a batch
    run earlier in this process may have quieted them), put back afterwards."""
    imported = {"distributed": "INFO", "distributed.client": "WARNING", "distributed.gc": "WARNING"}
    imported |= {"tornado": "CRITICAL", "tornado.application": "ERROR"}
    assert set(imported) == set(cli.DASK_LOGGERS)
    before = {name: logging.getLogger(name).level for name in imported}
    for name, level in imported.items():
        logging.getLogger(name).setLevel(level)
    yield
    for name, level in before.items():
        logging.getLogger(name).setLevel(level)


def test_without_verbose_a_batch_keeps_dask_and_tornado_notes_out_of_its_output(
    tmp_path, caplog, monkeypatch, dask_logger_levels
):
    """A Ctrl-C landing while distributed starts a call makes tornado log its failed cancel callback as an ERROR
    with a traceback, and a lost result makes distributed's client warn; once seen in a batch interrupted in CI
    (``test_hostile_inputs``). Only ``-v`` shows them."""
    real_run_batch = runner.run_batch

    def noisy_run_batch(*args, **kwargs):
        logging.getLogger("tornado.application").error("Exception in callback: the test's")
        logging.getLogger("distributed.client").warning("Couldn't gather 1 keys: the test's")
        return real_run_batch(*args, **kwargs)

    monkeypatch.setattr(runner, "run_batch", noisy_run_batch)
    clip = write_video(tmp_path / "take.mp4", synthetic_frames(4, SIZE, seed=0))
    assert cli.main(["-v", "batch", str(clip), "--out-dir", str(tmp_path / "loud"), "--crop", "full"]) == 0
    assert caplog.text.count("the test's") == 2
    caplog.clear()
    assert batch([clip], tmp_path / "quiet", "--workers", "1") == 0
    assert (tmp_path / "quiet" / "take.npz").is_file() and "the test's" not in caplog.text
