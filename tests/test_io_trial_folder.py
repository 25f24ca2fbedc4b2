"""Writing a trial folder from plain data (io/trial.py:write_trial_folder) and reading it back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from wildmotion.io.trial import read_trial, write_trial_folder
from wildmotion.synthetic.gallop import virtual_rig


def test_write_trial_folder_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    rig = virtual_rig(np.zeros(3), n_cameras=2)
    frames = np.arange(40, 46)
    keypoints = ["nose", "tail"]
    detections = rng.uniform(0.0, 500.0, size=(6, 2, 2, 2))
    detections[2, 1, 0] = np.nan
    likelihood = rng.uniform(0.1, 1.0, size=(6, 2, 2))
    likelihood[2, 1, 0] = 0.0
    offsets = {rig.names[1]: 3}
    folder = write_trial_folder(
        tmp_path / "trial",
        "my_trial",
        120.0,
        frames,
        rig,
        keypoints,
        detections,
        likelihood,
        {"subject": "cat", "notes": ["hand made"], "fps": 1.0},
        frame_offsets=offsets,
        scorer="net",
    )
    meta = json.loads((folder / "metadata.json").read_text())
    assert list(meta)[:2] == ["subject", "notes"]  # the given entries keep their order
    assert meta["fps"] == 120.0  # the arguments win
    assert meta["cam_sync"] == [
        {"cam": rig.names[0], "frame_offset": 0},
        {"cam": rig.names[1], "frame_offset": 3},
    ]
    assert sorted(p.name for p in (folder / "pose_2d").iterdir()) == [
        f"{cam}DLC.csv" for cam in rig.names
    ]
    second = (folder / "pose_2d" / f"{rig.names[1]}DLC.csv").read_text().splitlines()
    assert second[0].startswith("scorer,net") and second[3].startswith("37,")  # own video frames
    trial = read_trial(folder, keypoints)
    assert (meta["trial"], trial.subject, trial.fps) == ("my_trial", "cat", 120.0)
    np.testing.assert_array_equal(trial.frames, frames)
    assert trial.frame_offsets == {rig.names[0]: 0, rig.names[1]: 3}
    np.testing.assert_array_equal(trial.keypoints.to_numpy(), detections)
    np.testing.assert_array_equal(trial.likelihood.to_numpy(), likelihood)
    points = np.array([[0.1, 0.2, 0.3]])
    np.testing.assert_allclose(trial.rig.project(points), rig.project(points), atol=1e-9)


def test_write_trial_folder_checks_shapes(tmp_path: Path) -> None:
    rig = virtual_rig(np.zeros(3), n_cameras=2)
    with pytest.raises(ValueError, match="expected detections"):
        write_trial_folder(
            tmp_path,
            "t",
            100.0,
            np.arange(3),
            rig,
            ["a"],
            np.zeros((3, 2, 2, 2)),
            np.zeros((3, 2, 2)),
        )
