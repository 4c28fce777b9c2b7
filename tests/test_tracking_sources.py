"""Video sources: missing, corrupt and truncated inputs give clear errors or reported skips."""
import cv2
import numpy as np
import pytest

from tracking.sources import ArraySource, FileSource, ImageFolderSource, VideoSourceError, open_source


def _write_avi(path, n=12, size=(96, 64)):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, size)
    for i in range(n):
        writer.write(np.full((size[1], size[0], 3), (7 * i) % 256, np.uint8))
    writer.release()


def test_missing_video_names_the_file(tmp_path):
    with pytest.raises(VideoSourceError, match=r"nope\.mp4: video file not found"):
        FileSource(tmp_path / "nope.mp4")


def test_corrupt_video_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(VideoSourceError, match=r"bad\.mp4: .*(decode|decoded)"):
        FileSource(bad)


def test_video_frames_have_indices_and_timestamps(tmp_path):
    path = tmp_path / "v.avi"
    _write_avi(path)
    with FileSource(path) as src:
        frames = list(src)
    assert [f.index for f in frames] == list(range(12))
    assert frames[3].t == pytest.approx(3 / 30)
    assert frames[0].image.shape == (64, 96, 3)


def test_truncated_video_ends_with_a_report_not_a_crash(tmp_path):
    path = tmp_path / "v.avi"
    _write_avi(path, n=30)
    data = path.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    with FileSource(cut) as src:
        frames = list(src)
    assert 0 < len(frames) < 30


def test_image_folder_skips_and_reports_a_corrupt_image(tmp_path):
    for i in range(4):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), np.full((20, 30, 3), 50 * i, np.uint8))
    (tmp_path / "f002.png").write_bytes(b"not a png")
    src = open_source(tmp_path, fps=10)
    assert isinstance(src, ImageFolderSource)
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 3]
    assert frames[2].t == pytest.approx(0.3)
    assert any("f002.png" in e for e in src.events)


def test_empty_folder_is_a_clear_error(tmp_path):
    with pytest.raises(VideoSourceError, match="holds no images"):
        ImageFolderSource(tmp_path)


def test_array_source_skips_bad_frames():
    good = np.zeros((8, 8, 3), np.uint8)
    src = ArraySource([good, np.zeros((8, 8), np.float32), good])
    assert [f.index for f in src] == [0, 2]
    assert len(src.events) == 1


@pytest.mark.parametrize("suffix,fourcc", [(".mp4", "mp4v"), (".avi", "MJPG")])
def test_gray_frames_match_the_bgr_decode(tmp_path, suffix, fourcc):
    """FileSource(gray=True) decodes to the luma plane where it can; frames match cvtColor's grey."""
    path = tmp_path / f"v{suffix}"
    rng = np.random.default_rng(0)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 30, (96, 64))
    base = cv2.GaussianBlur(rng.integers(0, 256, (64, 96, 3), dtype=np.uint8), (0, 0), 3)
    for i in range(8):
        writer.write(np.roll(base, i, axis=1))
    writer.release()
    with FileSource(path) as a, FileSource(path, gray=True) as b:
        pairs = list(zip(a, b))
    assert len(pairs) == 8
    for fa, fb in pairs:
        assert fb.image.shape == (64, 96) and fb.index == fa.index
        diff = np.abs(fb.image.astype(int) - cv2.cvtColor(fa.image, cv2.COLOR_BGR2GRAY).astype(int))
        assert diff.mean() < 3.0
