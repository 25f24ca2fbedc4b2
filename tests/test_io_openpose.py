"""OpenPose-style JSON folders: reading, and the subject chosen across the cameras.

The trial written here is what a person-tracking pipeline gives on a busy scene: four cameras
around a walking subject; a bystander close to one camera (large and more confident than the
subject there, but in no other view); an experimenter standing in every view in every frame
(seen more often than the subject, who is occluded at times); a second walker who enters and
leaves; false detections
in two views; frames whose file is missing; frames where the subject is occluded in some
views (in two frames seen by one camera only); people listed in a shuffled order; the
confidences of RTMPose (some above 1); one camera two frames behind.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from wildmotion.errors import TrialError
from wildmotion.io.calibration import write_anipose_toml
from wildmotion.io.openpose import frame_number, read_openpose_folder
from wildmotion.io.pose_formats import format_for_count, keypoint_format, source_defaults
from wildmotion.io.trial import read_trial
from wildmotion.model.cameras import Camera, CameraRig

#: A standing person's COCO-17 keypoints in its own frame (x forward, y left, z up), m.
BODY = np.array(
    [
        [0.10, 0.00, 1.60],  # nose
        [0.08, 0.03, 1.65],
        [0.08, -0.03, 1.65],  # eyes
        [0.00, 0.07, 1.62],
        [0.00, -0.07, 1.62],  # ears
        [0.00, 0.18, 1.42],
        [0.00, -0.18, 1.42],  # shoulders
        [0.00, 0.22, 1.12],
        [0.00, -0.22, 1.12],  # elbows
        [0.05, 0.22, 0.85],
        [0.05, -0.22, 0.85],  # wrists
        [0.00, 0.10, 0.95],
        [0.00, -0.10, 0.95],  # hips
        [0.02, 0.10, 0.50],
        [0.02, -0.10, 0.50],  # knees
        [0.00, 0.10, 0.08],
        [0.00, -0.10, 0.08],  # ankles
    ]
)

CAMERAS = ["cam1", "cam2", "cam3", "cam4"]
OFFSETS = {"cam1": 0, "cam2": 2, "cam3": 0, "cam4": -1}
FIRST, N = 10, 60  # camera-1 frames 10..69
FPS = 30.0


def look_at(name: str, centre: np.ndarray, target: np.ndarray) -> Camera:
    forward = (target - centre) / np.linalg.norm(target - centre)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])
    matrix = [[1100.0, 0, 960.0], [0, 1100.0, 540.0], [0, 0, 1]]
    return Camera(name, "pinhole", matrix, np.zeros(5), rotation, -rotation @ centre, (1920, 1080))


def rig() -> CameraRig:
    cams = []
    for i, name in enumerate(CAMERAS):
        angle = np.radians(45 + 90 * i)
        centre = np.array([7 * np.cos(angle), 7 * np.sin(angle), 1.5])
        cams.append(look_at(name, centre, np.array([0.0, 0.0, 1.0])))
    return CameraRig(cams)


def pose(position: np.ndarray, heading: float, phase: float) -> np.ndarray:
    """The body at ``position`` facing ``heading`` (rad), legs and arms swinging by ``phase``."""
    body = BODY.copy()
    swing = 0.25 * np.sin(phase)
    body[[13, 15], 0] += swing  # left knee, ankle forward
    body[[14, 16], 0] -= swing
    body[[7, 9], 0] -= 0.5 * swing
    body[[8, 10], 0] += 0.5 * swing
    c, s = np.cos(heading), np.sin(heading)
    turn = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return body @ turn.T + position


class Scene:
    """Every person's 3D keypoints per trial frame, and what each camera detects of them."""

    def __init__(self, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.rig = rig()
        t = np.arange(N) / FPS
        start, end = np.array([-2.5, -0.6, 0.0]), np.array([2.5, 0.6, 0.0])
        heading = np.arctan2(*(end - start)[[1, 0]])
        subject = [pose(start + (end - start) * n / (N - 1), heading, 9 * t[n]) for n in range(N)]
        walker = [
            pose(np.array([3.0 - 0.15 * (n - 15), 2.3, 0.0]), np.pi, 8 * t[n]) for n in range(N)
        ]
        near_cam1 = self.rig["cam1"].center * np.array([0.62, 0.62, 0.0])
        bystander = pose(near_cam1, np.pi / 4 + np.pi, 0.0)
        experimenter = pose(np.array([-1.5, 2.0, 0.0]), -np.pi / 2, 0.0)  # in every view
        # (camera, frame) -> list of (who, (K, 3) x, y, c)
        self.detections: dict[tuple[str, int], list[tuple[str, np.ndarray]]] = {}
        self.missing_files = {("cam3", n) for n in range(20, 25)} | {("cam1", 40)}
        occluded = {("cam4", n) for n in range(30, 34)} | {("cam2", 12), ("cam1", 12)}
        occluded |= {(c, n) for c in ("cam2", "cam3", "cam4") for n in (50, 51)}
        for n in range(N):
            for cam in self.rig.cameras:
                found = []
                if (cam.name, n) not in occluded:
                    found.append(("subject", self._detect(cam, subject[n], rng, 0.45, 0.8)))
                if 15 <= n <= 45:
                    found.append(("walker", self._detect(cam, walker[n], rng, 0.8, 1.05)))
                if cam.name == "cam1":
                    found.append(("bystander", self._detect(cam, bystander, rng, 0.9, 1.0)))
                found.append(("experimenter", self._detect(cam, experimenter, rng, 0.6, 0.9)))
                if cam.name in ("cam2", "cam3") and n % 7 == 3:
                    found.append(("false", self._false(rng)))
                order = rng.permutation(len(found))
                self.detections[cam.name, n] = [found[i] for i in order]

    @staticmethod
    def _detect(cam: Camera, points: np.ndarray, rng, low: float, high: float) -> np.ndarray:
        uv = cam.project(points) + rng.normal(0.0, 1.5, size=(len(points), 2))
        conf = rng.uniform(low, high, size=len(points))
        lost = rng.random(len(points)) < 0.1
        out = np.column_stack([uv, conf])
        out[lost] = 0.0  # OpenPose writes 0, 0, 0 for a keypoint not found
        return out

    @staticmethod
    def _false(rng) -> np.ndarray:
        centre = rng.uniform([300, 300], [1600, 800])
        uv = centre + rng.normal(0, 60, size=(17, 2))
        return np.column_stack([uv, rng.uniform(0.3, 0.6, 17)])

    def subject_in(self, cam: str, n: int) -> np.ndarray | None:
        if (cam, n) in self.missing_files:
            return None
        for who, values in self.detections[cam, n]:
            if who == "subject":
                return values
        return None

    def write(self, folder: Path) -> Path:
        (folder / "calibration").mkdir(parents=True)
        write_anipose_toml(self.rig, folder / "calibration" / "calibration.toml")
        meta = {
            "fps": FPS,
            "start_frame": FIRST,
            "end_frame": FIRST + N - 1,
            "cameras": CAMERAS,
            "cam_sync": [{"cam": c, "frame_offset": o} for c, o in OFFSETS.items()],
            "subject": "person",
        }
        (folder / "metadata.json").write_text(json.dumps(meta))
        for cam in CAMERAS:
            out = folder / "pose_2d" / f"{cam}_json"
            out.mkdir(parents=True)
            for n in range(N):
                if (cam, n) in self.missing_files:
                    continue
                video = FIRST + n - OFFSETS[cam]
                people = [
                    {"person_id": [-1], "pose_keypoints_2d": [float(v) for v in d.ravel()]}
                    for _, d in self.detections[cam, n]
                ]
                name = out / f"{cam}_{video:012d}_keypoints.json"
                name.write_text(json.dumps({"version": 1.3, "people": people}))
            # a frame of the video outside the trial, with nobody in it
            (out / f"{cam}_{0:012d}_keypoints.json").write_text('{"version":1.3,"people":[]}')
        return folder


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene()


@pytest.fixture(scope="module")
def trial_folder(scene: Scene, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return scene.write(tmp_path_factory.mktemp("openpose") / "walk")


def test_the_scene_fools_a_most_confident_choice(scene: Scene) -> None:
    """In cam1 the bystander is more confident than the subject in every frame."""
    for n in range(N):
        people = dict(scene.detections["cam1", n])
        if "subject" in people:
            conf = {who: np.mean(d[:, 2][d[:, 2] > 0]) for who, d in people.items()}
            assert conf["bystander"] > conf["subject"]


def test_the_subject_is_chosen_in_every_frame(scene: Scene, trial_folder: Path) -> None:
    trial = read_trial(trial_folder)
    assert trial.keypoint_names == list(keypoint_format("coco_17").names)
    assert trial.pose_files["cam2"] == trial_folder / "pose_2d" / "cam2_json"
    xy, likelihood = trial.keypoints.to_numpy(), trial.likelihood.to_numpy()
    found = 0
    for c, cam in enumerate(CAMERAS):
        for n in range(N):
            expected = scene.subject_in(cam, n)
            if expected is None:  # a missing file, or the subject not in this view
                assert np.isnan(xy[n, c]).all() and (likelihood[n, c] == 0).all(), (cam, n)
                continue
            present = expected[:, 2] > 0
            np.testing.assert_allclose(xy[n, c][present], expected[present, :2], atol=1e-9)
            np.testing.assert_allclose(
                likelihood[n, c][present], np.minimum(expected[present, 2], 1.0), atol=1e-12
            )
            assert np.isnan(xy[n, c][~present]).all()
            found += 1
    # every view of the subject was found, the two frames seen by cam1 alone included
    assert found == sum(scene.subject_in(c, n) is not None for c in CAMERAS for n in range(N))


def test_model_markers_are_selected_by_name(trial_folder: Path) -> None:
    trial = read_trial(trial_folder, keypoint_names=["left_ankle", "nose"])
    assert trial.keypoint_names == ["left_ankle", "nose"]
    with pytest.raises(TrialError, match=r"cam1_json: body parts \['tail'\] requested"):
        read_trial(trial_folder, keypoint_names=["nose", "tail"])


def test_confidences_above_one_are_taken_as_one(trial_folder: Path, caplog) -> None:
    with caplog.at_level(logging.WARNING):
        folder = read_openpose_folder(trial_folder / "pose_2d" / "cam1_json")
    assert max(p[..., 2].max() for p in folder.people.values() if p.size) == 1.0
    assert "confidences above 1" in caplog.text
    assert folder.n_keypoints == 17 and folder.at(0).shape == (0, 17, 3)


def test_frame_numbers_come_from_the_last_number_of_the_name() -> None:
    assert frame_number("cam1_000000000042_keypoints.json") == 42
    assert frame_number("video3-17.json") == 17
    assert frame_number("keypoints.json") is None


def test_keypoint_formats_and_source_defaults_are_data() -> None:
    assert len(keypoint_format("COCO-17").names) == 17
    assert keypoint_format("halpe_26").names[:17] == keypoint_format("coco_17").names
    body = keypoint_format("body_25").names
    assert len(body) == 25 and body[1] == "neck" and body[8] == "mid_hip"
    assert format_for_count(26).name == "halpe_26" and format_for_count(5) is None
    assert source_defaults("deeplabcut").likelihood_threshold == 0.5
    assert source_defaults("openpose").likelihood_threshold == 0.3
    with pytest.raises(TrialError, match="unknown keypoint format 'body_19'; known formats:"):
        keypoint_format("body_19")


def write_frames(folder: Path, frames: dict[str, object]) -> Path:
    folder.mkdir(parents=True)
    for name, content in frames.items():
        text = content if isinstance(content, str) else json.dumps(content)
        (folder / name).write_text(text)
    return folder


@pytest.mark.parametrize(
    ("frames", "message"),
    [
        ({"a.json": {"people": []}}, r"a\.json: no frame number in the file name"),
        ({"f_1.json": "{nope"}, r"f_1\.json: malformed JSON"),
        ({"f_1.json": {"persons": []}}, r"f_1\.json: field 'people': expected a list"),
        (
            {"f_1.json": {"people": [{"pose_keypoints_2d": [1, 2]}]}},
            r"f_1\.json: field 'people\[0\]\.pose_keypoints_2d': expected 3 numbers",
        ),
        (
            {"f_1.json": {"people": [{"pose_keypoints_2d": [1, 2, -0.5]}]}},
            r"f_1\.json: field 'pose_keypoints_2d': expected finite numbers and confidences",
        ),
        (
            {
                "f_1.json": {"people": [{"pose_keypoints_2d": [1, 2, 0.5]}]},
                "f_2.json": {"people": [{"pose_keypoints_2d": [1, 2, 0.5, 3, 4, 0.5]}]},
            },
            r"f_2\.json: people with 2 keypoints, but earlier files of the folder have 1",
        ),
        (
            {"f_1.json": {"people": []}, "g_01.json": {"people": []}},
            r"files 'f_1\.json' and 'g_01\.json' have the same frame number 1",
        ),
        ({"f_1.json": {"people": []}}, r"no person in any of its 1 JSON files"),
    ],
)
def test_malformed_folders_are_refused(tmp_path: Path, frames: dict, message: str) -> None:
    folder = write_frames(tmp_path / "cam1", frames)
    with pytest.raises(TrialError, match=message):
        read_openpose_folder(folder)


def test_an_unknown_keypoint_count_needs_keypoint_format(scene: Scene, tmp_path: Path) -> None:
    folder = scene.write(tmp_path / "walk")
    for path in (folder / "pose_2d").glob("*/*.json"):
        content = json.loads(path.read_text())
        for person in content["people"]:
            person["pose_keypoints_2d"] = person["pose_keypoints_2d"][: 3 * 15]
        path.write_text(json.dumps(content))
    with pytest.raises(TrialError, match=r"15 keypoints a person.*set field 'keypoint_format'"):
        read_trial(folder)
    meta = json.loads((folder / "metadata.json").read_text())
    meta["keypoint_format"] = "coco_17"
    (folder / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(TrialError, match=r"'keypoint_format' 'coco_17' has 17 keypoints"):
        read_trial(folder)


def _mutations(rng: np.random.Generator, text: str) -> str:
    """One random corruption of a JSON text: bytes, tokens, numbers, structure."""
    choice = rng.integers(7)
    if choice == 0:  # flip a character
        i = int(rng.integers(len(text)))
        return text[:i] + chr(int(rng.integers(32, 127))) + text[i + 1 :]
    if choice == 1:  # truncate
        return text[: int(rng.integers(len(text)))]
    content = json.loads(text)
    people = content["people"]
    if choice == 2 and people:  # a number replaced by something else
        values = people[0]["pose_keypoints_2d"]
        values[int(rng.integers(len(values)))] = [
            "x",
            None,
            True,
            [],
            {},
            10**400,
            -1,
            1e308,
            float("nan"),
        ][int(rng.integers(9))]
    elif choice == 3 and people:  # a keypoint list of another length
        people[0]["pose_keypoints_2d"] = people[0]["pose_keypoints_2d"][: int(rng.integers(60))]
    elif choice == 4:  # people of another type
        content["people"] = [None, 3, "a", {}, [1, 2]][int(rng.integers(5))]
    elif choice == 5 and people:  # a person of another type
        people[0] = [None, 3, "a", {}, [1, 2, 3]][int(rng.integers(5))]
    else:  # the whole file of another type
        content = [[], None, 3, "people"][int(rng.integers(4))]
    return json.dumps(content)


def test_fuzzed_json_files_are_read_or_refused_with_the_file_named(
    trial_folder: Path, tmp_path: Path
) -> None:
    """200 seeded corruptions of one frame file: a sane read, or a TrialError naming it."""
    source = sorted((trial_folder / "pose_2d" / "cam2_json").glob("*.json"))[5]
    text = source.read_text()
    huge = tmp_path / "huge"  # an integer beyond float range (found by this test)
    huge.mkdir()
    (huge / "f_1.json").write_text('{"people": [{"pose_keypoints_2d": [1e999999, 1, 1]}]}')
    with pytest.raises(TrialError, match=r"f_1\.json: field 'pose_keypoints_2d'"):
        read_openpose_folder(huge)
    (huge / "f_1.json").write_text('{"people": [{"pose_keypoints_2d": [' + "9" * 400 + ", 1, 1]}]}")
    with pytest.raises(TrialError, match=r"f_1\.json: field 'people\[0\]\.pose_keypoints_2d'"):
        read_openpose_folder(huge)
    for seed in range(200):
        rng = np.random.default_rng(1000 + seed)
        folder = tmp_path / f"case{seed}"
        folder.mkdir()
        (folder / source.name).write_text(_mutations(rng, text))
        (folder / "cam2_000000000001_keypoints.json").write_text(
            json.dumps({"people": [{"pose_keypoints_2d": [1.0, 2.0, 0.5] * 17}]})
        )
        try:
            read = read_openpose_folder(folder)
        except TrialError as err:
            assert str(folder) in str(err), (seed, err)
            continue
        for people in read.people.values():
            assert people.shape[1:] == (read.n_keypoints, 3)
            conf = people[..., 2]
            assert ((conf >= 0) & (conf <= 1)).all()
            assert np.isfinite(people[..., :2][conf > 0]).all()


def test_the_experimenter_is_seen_more_but_moves_less(trial_folder: Path, monkeypatch) -> None:
    """Chosen by views alone, the experimenter standing in every view would be the subject."""
    from wildmotion.io import openpose

    monkeypatch.setattr(openpose, "CLOSE_SCORE", 1.0)
    trial = read_trial(trial_folder, keypoint_names=["nose"])
    # the experimenter stands at x = -1.5 m for the whole trial, the subject walks 5 m
    nose = trial.keypoints.sel(view="cam3", keypoint="nose").to_numpy()
    moved = np.nanmax(nose[:, 0]) - np.nanmin(nose[:, 0])
    assert moved < 10  # px: the standing experimenter's nose


def test_each_trial_of_a_batch_gets_its_own_source_defaults(
    trial_folder: Path, tmp_path: Path
) -> None:
    """A study mixing pose tools: options given once, each trial's threshold its source's."""
    import wildmotion as wm

    given = wm.FteOptions(likelihood_threshold=0.5, max_iter=321, uncertainty=False)
    mixed = wm.with_source_defaults(trial_folder, "fte", given)
    assert mixed.likelihood_threshold == 0.3  # OpenPose-style JSON
    assert mixed.max_iter == 321 and mixed.uncertainty is False  # the rest as given
    kinetic = wm.with_source_defaults(trial_folder, "kfte-freeform", wm.KfteOptions(fte=given))
    assert kinetic.fte.likelihood_threshold == 0.3 and kinetic.fte.max_iter == 321
    from wildmotion.synthetic.folder import write_synthetic_trial
    from wildmotion.synthetic.gallop import make_synthetic_trial

    synthetic = make_synthetic_trial(n_frames=12, n_cameras=3, seed=0)
    demo = write_synthetic_trial(synthetic, tmp_path / "demo")  # DeepLabCut files: 0.5
    low = wm.FteOptions(likelihood_threshold=0.2, max_iter=321, uncertainty=False)
    [outcome] = wm.fit_many([demo], tmp_path / "out", "fte", low, source_defaults=True)
    assert outcome.ok, outcome.error
    estimate = wm.open_estimate(outcome.estimate_path)
    assert estimate.attrs["likelihood_threshold"] == 0.5
    assert estimate.attrs["options"]["max_iter"] == 321
    [again] = wm.fit_many([demo], tmp_path / "out", "fte", low, source_defaults=True)
    assert again.skipped  # the same settings: its inputs hash matches
