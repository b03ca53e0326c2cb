"""Packed renders: WebP copies of render shards that the dataset reads as it reads the PNGs."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.test_render_dataset import write_shard
from training.data.backgrounds import BackgroundPool
from training.data.render_dataset import RenderedHandDataset
from training.render.pack_renders import main, pack_renders


@pytest.fixture
def pool(tmp_path) -> BackgroundPool:
    folder = tmp_path / "backgrounds"
    folder.mkdir()
    cv2.imwrite(str(folder / "astronaut.png"), np.full((200, 300, 3), 120, np.uint8))
    return BackgroundPool.from_folder(folder)


def test_packed_shards_give_the_same_labels_and_the_images_within_the_webp_loss(tmp_path, pool):
    source = tmp_path / "renders"
    write_shard(source / "shard_00000", count=3)
    write_shard(source / "shard_00001", count=2)
    report = pack_renders(source, tmp_path / "packed")
    assert (report.shards, report.images) == (2, 5)
    assert report.packed_bytes == sum(path.stat().st_size for path in (tmp_path / "packed").glob("*/*.webp"))
    png = cv2.imread(str(source / "shard_00001" / "00001.png"), cv2.IMREAD_UNCHANGED)
    webp = cv2.imread(str(tmp_path / "packed" / "shard_00001" / "00001.webp"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(webp[..., 3], png[..., 3])  # the alpha channel is lossless

    original, packed = (RenderedHandDataset([folder], pool, augment=None) for folder in (source, tmp_path / "packed"))
    assert len(packed) == 5
    for index in range(5):
        expected, got = (data.sample(index, np.random.default_rng(index)) for data in (original, packed))
        for name in ("uv", "xyz", "visible"):
            np.testing.assert_array_equal(got[name], expected[name], err_msg=name)
        difference = np.abs(got["images"].astype(np.float64) - expected["images"].astype(np.float64))
        assert 0.0 < difference.mean() < 0.02 * np.ptp(expected["images"])
    settings = packed.description()["dirs"][0]["packed"]
    assert settings == {"from": str(source.resolve()), "format": "webp", "quality": 90}


def test_a_pack_takes_whole_shards_up_to_its_limit_and_resumes_only_as_it_started(tmp_path, capsys):
    source, out = tmp_path / "renders", tmp_path / "packed"
    for shard in range(3):
        write_shard(source / f"shard_{shard:05d}", count=4)
    first = pack_renders(source, out, max_images=7)
    assert (first.shards, first.images) == (1, 4)
    kept = out / "shard_00000" / "00000.webp"
    kept.write_bytes(b"marker")  # a resumed pack must skip the shard it has, not write it again
    (out / "shard_00001").mkdir()  # a pack stopped inside its second shard: no labels.npz there yet

    with pytest.raises(ValueError, match="packed with quality 90, now 80; use the same source and quality"):
        pack_renders(source, out, quality=80)
    main([str(source), str(out)])
    assert "12 images in 3 shards" in capsys.readouterr().out
    assert kept.read_bytes() == b"marker"
    assert len(list(out.glob("shard_*/labels.npz"))) == 3 and len(list(out.glob("shard_00001/*.webp"))) == 4

    with pytest.raises(ValueError, match="holds shard_00001, which this pack leaves out"):
        pack_renders(source, out, max_images=4)
    with pytest.raises(ValueError, match="its 4 images are more than --max-images 3; nothing to pack"):
        pack_renders(source, tmp_path / "small", max_images=3)
    with pytest.raises(ValueError, match="needs a folder of its own"):
        pack_renders(source, source)


def test_unreadable_renders_and_labels_are_named(tmp_path, capsys):
    write_shard(tmp_path / "renders" / "shard_00000", labels=False)
    with pytest.raises(SystemExit):
        main([str(tmp_path / "renders"), str(tmp_path / "packed")])
    assert f"{tmp_path / 'renders'}: no complete shard (shard_*/labels.npz) to pack" in capsys.readouterr().err
    with pytest.raises(ValueError, match="quality must be 1 to 100"):
        pack_renders(tmp_path / "renders", tmp_path / "packed", quality=0)

    labels = tmp_path / "renders" / "shard_00000" / "labels.npz"
    labels.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=rf"{labels}: not a readable labels file"):
        pack_renders(tmp_path / "renders", tmp_path / "packed")
    write_shard(tmp_path / "more" / "shard_00000")
    (tmp_path / "more" / "shard_00000" / "00002.png").unlink()
    with pytest.raises(SystemExit):
        main([str(tmp_path / "more"), str(tmp_path / "packed")])
    assert "shard_00000/00002.png: not a readable 8-bit RGBA render" in capsys.readouterr().err
    # The pack stopped inside its first shard; its settings were written first, so its resume is checked too.
    with pytest.raises(SystemExit):
        main([str(tmp_path / "more"), str(tmp_path / "packed"), "--quality", "50"])
    assert "packed with quality 90, now 50" in capsys.readouterr().err
