"""Overlays of the estimate on each camera's video (viz/overlay.py, `wildmotion overlay`).

The videos are made here: uniform grey frames written with cv2.VideoWriter.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import xarray as xr
from test_io_export import _estimate
from typer.testing import CliRunner

from wildmotion.errors import OutputError
from wildmotion.model.estimate import rig_from_estimate
from wildmotion.viz.overlay import OverlayProgress, residual_colour, write_overlays

runner = CliRunner()
GREY = 90


def _video(path: Path, size: tuple[int, int], n_frames: int, fps: float = 200.0) -> Path:
    """A video of ``n_frames`` uniform grey frames (MJPG .avi)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    for _ in range(n_frames):
        writer.write(np.full((size[1], size[0], 3), GREY, np.uint8))
    writer.release()
    return path


def _frames(path: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    ok, image = capture.read()
    while ok:
        frames.append(image)
        ok, image = capture.read()
    capture.release()
    return frames


def _short_estimate() -> xr.Dataset:
    """The hand-made estimate at camera-1 frames 3-7 (cam2 is 2 frames behind: video 1-5)."""
    ds = _estimate()
    return ds.assign_coords(frame=np.arange(3, 8), time=("frame", np.arange(3, 8) / 200.0))


def _near(pixel: np.ndarray, bgr: tuple[int, int, int], tol: int = 60) -> bool:
    return bool(np.all(np.abs(pixel.astype(int) - np.asarray(bgr)) <= tol))


def test_residual_colours_run_from_green_to_red():
    assert residual_colour(0.0, 20.0) == (0, 255, 0)
    assert residual_colour(10.0, 20.0) == (0, 255, 255)  # yellow
    assert residual_colour(20.0, 20.0) == (0, 0, 255) == residual_colour(99.0, 20.0)
    assert residual_colour(float("nan"), 20.0) == (0, 0, 255)


def test_overlays_draw_the_estimate_on_its_frames_only(tmp_path: Path):
    ds = _short_estimate()
    rig = rig_from_estimate(ds)
    size = rig.cameras[0].image_size
    videos = {c.name: _video(tmp_path / f"{c.name}.avi", size, 10) for c in rig.cameras}
    seen: list[OverlayProgress] = []
    # MJPG: each frame coded alone, so that a frame copied unchanged reads back as it was
    paths = write_overlays(None, ds, videos, tmp_path / "out", progress=seen.append, codec="MJPG")
    assert paths == [tmp_path / "out" / "cam1_overlay.avi", tmp_path / "out" / "cam2_overlay.avi"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [p.name for p in paths]
    assert [s.done for s in seen] == list(range(1, 21)) and {s.total for s in seen} == {20}
    assert [s.camera for s in seen] == ["cam1"] * 10 + ["cam2"] * 10
    position = ds["position"].to_numpy()
    for j, (camera, path) in enumerate(zip(rig.cameras, paths, strict=True)):
        frames = _frames(path)
        assert len(frames) == 10  # every video frame: those outside the estimate unchanged
        assert all(f.shape == (size[1], size[0], 3) for f in frames)
        offset = ds.attrs["frame_offsets"][camera.name]
        drawn = [n for n in range(10) if 3 <= n + offset <= 7]
        assert drawn == ([3, 4, 5, 6, 7] if j == 0 else [1, 2, 3, 4, 5])
        for n, image in enumerate(frames):
            if n not in drawn:
                assert np.abs(image.astype(int) - GREY).max() < 25, (camera.name, n)
                continue
            i = n + offset - 3
            uv = np.rint(camera.project(position[i])).astype(int)
            for k in range(2):  # every projected marker changed colour
                assert np.abs(image[uv[k, 1], uv[k, 0]].astype(int) - GREY).max() > 60
            # detections coloured by residual: the paw's in cam1 (0 px) green; its cam2
            # detection is below the likelihood threshold (a grey ring, white marker inside)
            paw = np.rint(ds["detection"].to_numpy()[i, j, 1]).astype(int)
            if j == 0:
                assert _near(image[paw[1], paw[0]], (0, 255, 0))
            else:
                assert _near(image[paw[1], paw[0]], (255, 255, 255))
            nose = np.rint(ds["detection"].to_numpy()[i, j, 0]).astype(int)
            expected = residual_colour(5.0 if j == 0 else 1.0, 20.0)
            assert _near(image[nose[1], nose[0]], expected)
            legend = image[15:60, 15:200].astype(int)  # the legend box darkens the frame
            assert np.median(legend) < GREY - 20


def test_overlays_refuse_what_they_cannot_draw(tmp_path: Path):
    ds = _short_estimate()
    size = rig_from_estimate(ds).cameras[0].image_size
    video = _video(tmp_path / "cam1.avi", size, 4)
    with pytest.raises(ValueError, match="camera.s. cam7 not in the estimate; its cameras: cam1"):
        write_overlays(None, ds, {"cam7": video}, tmp_path / "out")
    with pytest.raises(FileNotFoundError, match="video file not found"):
        write_overlays(None, ds, {"cam1": tmp_path / "none.avi"}, tmp_path / "out")
    (tmp_path / "bad.avi").write_text("not a video")
    with pytest.raises(ValueError, match="OpenCV cannot read this video|no frame"):
        write_overlays(None, ds, {"cam1": tmp_path / "bad.avi"}, tmp_path / "out")
    assert not list((tmp_path / "out").glob("*.mp4"))  # nothing left half-written
    write_overlays(None, ds, {"cam1": video}, tmp_path / "out")
    with pytest.raises(OutputError, match="already holds cam1_overlay.mp4; pass --overwrite"):
        write_overlays(None, ds, {"cam1": video}, tmp_path / "out")
    write_overlays(None, ds, {"cam1": video}, tmp_path / "out", overwrite=True, codec="MJPG")
    assert len(_frames(tmp_path / "out" / "cam1_overlay.avi")) == 4
    assert not list((tmp_path / "out").glob(".*"))  # no temporary file left


@pytest.mark.slow
def test_overlay_command_on_a_fitted_trial(tmp_path: Path):
    """`wildmotion overlay TRIAL ESTIMATE --video CAM=FILE --out DIR` after a fit."""
    from wildmotion.cli.main import app
    from wildmotion.io.estimate import read_estimate
    from wildmotion.synthetic.folder import write_synthetic_trial
    from wildmotion.synthetic.gallop import make_synthetic_trial

    trial = write_synthetic_trial(make_synthetic_trial(n_frames=10), tmp_path / "trial")
    fit = runner.invoke(app, ["fit", str(trial), "--out", str(tmp_path / "fit")])
    assert fit.exit_code == 0, fit.output
    estimate = tmp_path / "fit" / "estimate.nc"
    ds = read_estimate(estimate)
    camera = rig_from_estimate(ds).cameras[1]
    last = int(ds["frame"].to_numpy()[-1])
    video = _video(tmp_path / "v.avi", camera.image_size, last + 3)
    args = ["overlay", str(trial), str(estimate), "--video", f"{camera.name}={video}"]
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "o")])
    assert result.exit_code == 0, result.output
    assert f"{camera.name}_overlay.mp4" in " ".join(result.output.split())
    frames = _frames(tmp_path / "o" / f"{camera.name}_overlay.mp4")
    assert len(frames) == last + 3
    first = int(ds["frame"].to_numpy()[0])
    assert np.abs(frames[first].astype(int) - GREY).max() > 60  # drawn
    after = np.abs(frames[last + 1].astype(int) - GREY)  # after the estimate: a copy (mp4v
    assert np.mean(after > 40) < 0.001  # codes frames from the previous ones: a faint trace)
    other = write_synthetic_trial(make_synthetic_trial(n_frames=6), tmp_path / "other")
    result = runner.invoke(app, ["overlay", str(other), *args[2:], "--out", str(tmp_path / "p")])
    assert result.exit_code == 1 and "not of 'other'" in " ".join(result.output.split())
    result = runner.invoke(app, [*args[:4], "cam1", "--out", str(tmp_path / "p")])
    assert result.exit_code == 2 and "expected CAMERA=FILE" in result.output
