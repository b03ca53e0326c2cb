"""Real-photo sets from repositories' samples and fixtures (training.evaluation.fixture_sets): repositories built in
each source's layout with real git, assembled at their commit through real_sets' command, read back as
evaluate_real reads them."""

import json
import subprocess

import cv2
import numpy as np
import pytest

from training.evaluation import real_sets
from training.evaluation.evaluate_real import read_labelled
from training.evaluation.fixture_sets import ASL_FRAME_STEP, write_fixture_set


def commit_tree(folder, files):
    """A git repository in ``folder`` holding ``files`` (path → bytes or text) in one commit; returns its hash."""
    for path, content in files.items():
        (folder / path).parent.mkdir(parents=True, exist_ok=True)
        (folder / path).write_bytes(content if isinstance(content, bytes) else content.encode())
    git = ["git", "-C", str(folder), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run(["git", "init", "-q", str(folder)], check=True)
    subprocess.run([*git, "add", "-A"], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "fixture"], check=True)
    return subprocess.run([*git, "rev-parse", "HEAD"], check=True, capture_output=True, text=True).stdout.strip()


def jpeg(width, height, shade=128):
    return cv2.imencode(".jpg", np.full((height, width, 3), shade, np.uint8))[1].tobytes()


def points(offset):
    return [[offset + 10.0 * j, 20.0 + 5.0 * j] for j in range(21)]


def test_cmu_manual_keeps_crops_with_wrist_and_middle_mcp_and_unlabels_points_outside(tmp_path):
    outside = points(30)
    outside[20] = [-5.0, 40.0]
    no_wrist = points(30)
    no_wrist[0] = [-1.0, -1.0]
    commit = commit_tree(
        tmp_path / "repo",
        {
            "dataset/CMUHand/label/a_l.json": json.dumps({"hand_pts_crop": outside}),
            "dataset/CMUHand/data/a_l.jpg": jpeg(368, 368),
            "dataset/CMUHand/label/b_r.json": json.dumps({"hand_pts_crop": no_wrist}),
            "dataset/CMUHand/data/b_r.jpg": jpeg(368, 368),
        },
    )
    assert write_fixture_set("cmu-manual", [tmp_path / "repo" / ".git"], tmp_path / "set", [commit]) == 1
    (hand,) = read_labelled(tmp_path / "set")
    assert hand.image.name == "a_l.jpg" and hand.side == "left" and hand.kind == "truth"
    assert hand.labelled.tolist() == [True] * 20 + [False]
    np.testing.assert_allclose(hand.uv[:20], np.array(points(30))[:20])


def test_coco_wholebody_reads_image_1000_from_one_repository_and_its_photo_from_another_scaled(tmp_path):
    flat = [value for x, y in points(100) for value in (x, y, 2)]
    unlabelled_middle = list(flat)
    unlabelled_middle[9 * 3 + 2] = 0
    truth = {
        "images": [{"id": 1000, "file_name": "000000001000.jpg"}, {"id": 785, "file_name": "000000000785.jpg"}],
        "annotations": [
            {"image_id": 1000, "lefthand_valid": True, "lefthand_kpts": flat, "righthand_valid": False,
             "righthand_kpts": flat},
            {"image_id": 1000, "lefthand_valid": True, "lefthand_kpts": unlabelled_middle, "righthand_valid": True,
             "righthand_kpts": flat},
            {"image_id": 785, "lefthand_valid": True, "lefthand_kpts": flat, "righthand_valid": True,
             "righthand_kpts": flat},
        ],
    }  # fmt: skip
    labels = commit_tree(tmp_path / "labels", {"evaluation/example_gt.json": json.dumps(truth)})
    photo = commit_tree(tmp_path / "photo", {"images/000000001000.jpg": jpeg(480, 360)})
    git_dirs = [tmp_path / "labels" / ".git", tmp_path / "photo" / ".git"]
    assert write_fixture_set("coco-wholebody-1000", git_dirs, tmp_path / "set", [labels, photo]) == 2
    hands = read_labelled(tmp_path / "set")
    assert [hand.side for hand in hands] == ["left", "right"]
    np.testing.assert_allclose(hands[0].uv, 0.75 * np.array(points(100)))
    assert all(hand.image.name == "000000001000.jpg" and hand.labelled.all() for hand in hands)


def test_the_asl_clips_every_13th_frame_is_decoded_with_the_landmarks_expected_for_it(tmp_path):
    clip = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (64, 48))
    for index in range(30):
        writer.write(np.full((48, 64, 3), 8 * index, np.uint8))
    writer.release()
    expected = [[[float(index), 2.0 * j, 0.1] for j in range(21)] for index in range(30)]
    commit = commit_tree(
        tmp_path / "repo",
        {
            "hand-pose-detection/test_data/asl_hand.25fps.mp4": clip.read_bytes(),
            "hand-pose-detection/test_data/asl_hand.full.json": json.dumps(expected),
        },
    )
    assert write_fixture_set("tfjs-asl-video", [tmp_path / "repo" / ".git"], tmp_path / "set", [commit]) == 3
    hands = read_labelled(tmp_path / "set")
    frames = [0, ASL_FRAME_STEP, 2 * ASL_FRAME_STEP]
    assert [hand.image.name for hand in hands] == [f"frame_{index:04d}.png" for index in frames]
    assert [float(hand.uv[0, 0]) for hand in hands] == frames
    shades = [float(cv2.imread(str(hand.image)).mean()) for hand in hands]
    np.testing.assert_allclose(shades, [8.0 * index for index in frames], atol=3.0)  # the frame that was written
    assert json.loads((tmp_path / "set" / "labels_21kp.json").read_text())["label_kind"].startswith("model output")


def test_a_missing_commit_or_a_wrong_count_of_repositories_is_named(tmp_path, capsys):
    commit = commit_tree(tmp_path / "repo", {"README": "nothing here"})
    git_dir = tmp_path / "repo" / ".git"
    with pytest.raises(SystemExit):
        real_sets.main(["uci-hand", "--git-dir", str(git_dir), "--out", str(tmp_path / "set")])
    error = capsys.readouterr().err
    assert f"{git_dir}: git show c5f887d21ddfac8c5bb0cc961e2c4b8bce265292:dataset/UCIHand" in error
    assert ("does not exist" in error or "invalid object name" in error) and not (tmp_path / "set").exists()
    with pytest.raises(ValueError, match=f"dataset/CMUHand/label is missing or empty at {commit}"):
        write_fixture_set("cmu-manual", [git_dir], tmp_path / "set", [commit])
    with pytest.raises(SystemExit):
        real_sets.main(["uci-hand", "--git-dir", str(tmp_path / "nowhere"), "--out", str(tmp_path / "set")])
    assert "nowhere: git show" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        real_sets.main(["coco-wholebody-1000", "--git-dir", str(tmp_path / "repo"), "--out", str(tmp_path / "set")])
    assert "coco-wholebody-1000 reads 2 repositories (jin-s13/COCO-WholeBody, PINTO0309/" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        real_sets.main(["tfjs-hands", "--out", str(tmp_path / "set")])
    assert "tfjs-hands needs --git-dir and --out" in capsys.readouterr().err


def test_tfjs_hands_reads_the_landmarks_its_typescript_test_expects(tmp_path):
    hands_ts = ",\n".join("  [" + ", ".join(f"[{x:g}, {y:g}]" for x, y in points(k * 300)) + "]" for k in (0, 1))
    test = f"const X = 1;\nconst EXPECTED_HAND_KEYPOINTS_PREDICTION = [\n{hands_ts},\n];\nconst Y = [[1, 2]];\n"
    commit = commit_tree(
        tmp_path / "repo",
        {"hand-pose-detection/src/tfjs/tfjs_test.ts": test, "hand-pose-detection/test_data/hands.jpg": jpeg(720, 382)},
    )
    assert write_fixture_set("tfjs-hands", [tmp_path / "repo" / ".git"], tmp_path / "set", [commit]) == 2
    hands = read_labelled(tmp_path / "set")
    np.testing.assert_allclose(np.stack([hand.uv for hand in hands]), [points(0), points(300)])
