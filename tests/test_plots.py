from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from wildmotion.io.skeleton import load_skeleton
from wildmotion.model.cameras import Camera, CameraRig
from wildmotion.model.estimate import rig_to_attr, skeleton_attrs
from wildmotion.viz.calibration import (
    keypoint_centroid_track,
    plot_camera_layout,
    write_camera_layout,
)
from wildmotion.viz.estimate import (
    plot_grf,
    plot_joint_kinetics,
    plot_reprojection,
    plot_reprojection_errors,
    plot_vertical_grf_bw,
    reprojection_errors,
    write_report,
)

FEET = ["HFL", "HFR", "HBL", "HBR"]
FPS = 200.0
N_FRAMES = 30
#: Contact windows (frame indices, inclusive) of the synthetic gallop.
STANCES = {"HFL": (12, 20), "HFR": (4, 12), "HBL": (20, 27), "HBR": (1, 8)}
BODY_WEIGHT = 300.0


def side_camera(name: str, side: float) -> Camera:
    """A pinhole camera 5 m to the side of the track (``side`` = -1 or +1), looking at it."""
    # rows: image right, image down (-z), viewing direction (towards the track, -side * y)
    rotation = np.array([[-side, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -side, 0.0]])
    centre = np.array([0.0, 5.0 * side, 0.5])
    k = [[1500.0, 0.0, 640.0], [0.0, 1500.0, 512.0], [0.0, 0.0, 1.0]]
    return Camera(name, "pinhole", k, np.zeros(5), rotation, -rotation @ centre, (1280, 1024))


def cheetah_pose(markers: list[str]) -> np.ndarray:
    """A rough standing cheetah (m), running along -x."""
    base = {
        "nose": (-0.75, 0.0, 0.70),
        "r_eye": (-0.70, -0.04, 0.74),
        "l_eye": (-0.70, 0.04, 0.74),
        "neck_base": (-0.45, 0.0, 0.70),
        "spine": (-0.05, 0.0, 0.72),
        "tail_base": (0.35, 0.0, 0.68),
        "tail1": (0.65, 0.0, 0.55),
        "tail2": (0.95, 0.0, 0.45),
    }
    for side, y in (("r", -0.1), ("l", 0.1)):
        base |= {
            f"{side}_shoulder": (-0.40, y, 0.55),
            f"{side}_front_knee": (-0.35, y, 0.35),
            f"{side}_front_ankle": (-0.38, y, 0.10),
            f"{side}_front_paw": (-0.45, y, 0.0),
            f"{side}_hip": (0.30, y, 0.55),
            f"{side}_back_knee": (0.20, y, 0.35),
            f"{side}_back_ankle": (0.35, y, 0.15),
            f"{side}_back_paw": (0.30, y, 0.0),
        }
    return np.array([base[m] for m in markers])


def make_estimate(kinetic: bool = True) -> xr.Dataset:
    rng = np.random.default_rng(1)
    skeleton = load_skeleton("cheetah")
    markers = skeleton.marker_names
    joints = skeleton.joint_angle_names
    rig = CameraRig([side_camera("cam1", -1.0), side_camera("cam2", 1.0)])
    frames = np.arange(100, 100 + N_FRAMES)
    shift = np.zeros((N_FRAMES, 1, 3))
    shift[:, 0, 0] = -0.05 * np.arange(N_FRAMES)
    position = cheetah_pose(markers)[None] + shift
    projection = rig.project(position).transpose(1, 0, 2, 3)  # (frame, view, keypoint, uv)
    detection = projection + rng.normal(scale=3.0, size=projection.shape)
    detection[0, 1, :3] = np.nan
    likelihood = rng.uniform(0.2, 1.0, size=projection.shape[:3])
    likelihood[np.isnan(detection[..., 0])] = np.nan
    data = {
        "position": (("frame", "keypoint", "space"), position, {"units": "m"}),
        "joint_angle": (
            ("frame", "joint"),
            0.3 * np.sin(np.linspace(0, 2 * np.pi, N_FRAMES))[:, None]
            + 0.01 * np.arange(len(joints)),
            {"units": "rad"},
        ),
        "reprojection_residual": (("frame", "view", "keypoint", "uv"), projection - detection),
        "detection": (("frame", "view", "keypoint", "uv"), detection),
        "likelihood": (("frame", "view", "keypoint"), likelihood),
    }
    coords = {
        "frame": frames,
        "time": ("frame", frames / FPS),
        "keypoint": markers,
        "space": ["x", "y", "z"],
        "view": rig.names,
        "uv": ["u", "v"],
        "joint": joints,
    }
    attrs = {
        "trial": "synthetic_gallop",
        "method": "kfte-sinusoidal" if kinetic else "fte",
        "fps": FPS,
        "likelihood_threshold": 0.5,
        "cameras": rig_to_attr(rig),
        **skeleton_attrs(skeleton),
    }
    if kinetic:
        contact = np.zeros((N_FRAMES, len(FEET)), dtype=np.int8)
        grf = np.zeros((N_FRAMES, len(FEET), 3))
        for j, foot in enumerate(FEET):
            a, b = STANCES[foot]
            contact[a : b + 1, j] = 1
            phase = np.linspace(0.0, np.pi, b - a + 1)
            grf[a : b + 1, j, 2] = 2.0 * BODY_WEIGHT * np.sin(phase)
            grf[a : b + 1, j, 0] = 0.3 * BODY_WEIGHT * np.sin(2 * phase)
        prior = grf * 0.9
        grf[[0, -1]] = np.nan
        torque = 20.0 * np.cos(np.linspace(0, 3 * np.pi, N_FRAMES))[:, None] * np.ones(len(joints))
        torque[[0, -1]] = np.nan
        coords["foot"] = FEET
        paws = [
            markers.index(m) for m in ("l_front_paw", "r_front_paw", "l_back_paw", "r_back_paw")
        ]
        data |= {
            "foot_position": (("frame", "foot", "space"), position[:, paws], {"units": "m"}),
            "torque": (("frame", "joint"), torque, {"units": "N m"}),
            "grf": (("frame", "foot", "space"), grf, {"units": "N"}),
            "grf_prior": (("frame", "foot", "space"), prior, {"units": "N"}),
            "contact": (("frame", "foot"), contact),
        }
        attrs["body_weight_N"] = BODY_WEIGHT
    return xr.Dataset(data, coords=coords, attrs=attrs)


def make_plates(ds: xr.Dataset) -> xr.DataArray:
    plates = ds["grf"].fillna(0.0) * 1.05
    plates.loc[{"foot": "HFL", "space": "x"}] = np.nan  # horizontal component unknown
    return plates.drop_vars("time")


def assert_labelled(fig: Figure) -> None:
    for ax in fig.axes:
        assert ax.get_ylabel(), ax
    assert any(ax.get_xlabel() for ax in fig.axes)
    assert fig.get_suptitle() or all(ax.get_title() for ax in fig.axes)


@pytest.fixture(scope="module")
def kinetic() -> xr.Dataset:
    return make_estimate(kinetic=True)


@pytest.fixture(scope="module")
def kinematic() -> xr.Dataset:
    return make_estimate(kinetic=False)


def test_plot_grf(kinetic: xr.Dataset) -> None:
    fig = plot_grf(kinetic, make_plates(kinetic))
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 4
    assert [ax.get_title() for ax in fig.axes] == [
        "Fore left (HFL)",
        "Fore right (HFR)",
        "Hind left (HBL)",
        "Hind right (HBR)",
    ]
    assert all(ax.get_xlabel() == "Time (ms)" and ax.get_ylabel() == "Force (N)" for ax in fig.axes)
    # estimate Fz, Fx, prior Fz, Fx, plates Fz (+ Fx except HFL) + zero line
    assert len(fig.axes[0].lines) == 1 + 2 + 2 + 1
    assert len(fig.axes[1].lines) == 1 + 2 + 2 + 2
    assert fig.legends
    # without plates and prior
    fig = plot_grf(kinetic.drop_vars("grf_prior"))
    assert len(fig.axes[0].lines) == 3


def test_plot_grf_needs_grf(kinematic: xr.Dataset) -> None:
    with pytest.raises(ValueError, match="grf"):
        plot_grf(kinematic)


def test_plot_vertical_grf_bw(kinetic: xr.Dataset) -> None:
    fig = plot_vertical_grf_bw(kinetic, make_plates(kinetic))
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 2  # forces + footfall diagram
    ax = fig.axes[0]
    assert "body weight" in ax.get_ylabel()
    labels = ax.get_legend_handles_labels()[1]
    assert "force plates" in labels and "1 body weight" in labels
    total = ax.lines[0].get_ydata()
    np.testing.assert_allclose(
        total[1:-1], kinetic["grf"].sel(space="z").sum("foot")[1:-1] / BODY_WEIGHT
    )
    assert fig.axes[1].get_xlabel() == "Time (ms)"
    no_contact = kinetic.drop_vars("contact")
    assert len(plot_vertical_grf_bw(no_contact).axes) == 1


def test_plot_vertical_grf_bw_needs_body_weight(kinetic: xr.Dataset) -> None:
    ds = kinetic.copy()
    ds.attrs = {k: v for k, v in ds.attrs.items() if k != "body_weight_N"}
    with pytest.raises(ValueError, match="body weight"):
        plot_vertical_grf_bw(ds)
    ds.attrs["body_mass_kg"] = 30.0
    assert isinstance(plot_vertical_grf_bw(ds), Figure)


def test_plot_joint_kinetics(kinetic: xr.Dataset) -> None:
    fig = plot_joint_kinetics(kinetic)
    # six panels (fore shoulder, knee, ankle; hind hip, knee, ankle) in two rows of three,
    # each an angle axes above a torque axes
    assert len(fig.axes) == 12
    assert_labelled(fig)
    assert fig.axes[0].get_ylabel() == "Joint angle (deg)"
    assert fig.axes[3].get_ylabel() == "Joint torque (N m)"
    assert fig.axes[3].get_xlabel() == "Stance (%)"
    left = fig.axes[0].lines[0]
    a, b = STANCES["HFL"]
    assert len(left.get_xdata()) == b - a + 1
    assert left.get_xdata()[0] == 0 and left.get_xdata()[-1] == 100
    expected = np.degrees(kinetic["joint_angle"].sel(joint="l_shoulder_pitch")[a : b + 1])
    np.testing.assert_allclose(left.get_ydata(), expected)


def test_plot_joint_kinetics_includes_the_knees(kinetic: xr.Dataset) -> None:
    fig = plot_joint_kinetics(kinetic)
    titles = [ax.get_title().split("\n")[0] for ax in fig.axes if ax.get_title()]
    assert titles == [
        "Fore shoulder (HFL, HFR)",
        "Fore knee (HFL, HFR)",
        "Fore ankle (HFL, HFR)",
        "Hind hip (HBL, HBR)",
        "Hind knee (HBL, HBR)",
        "Hind ankle (HBL, HBR)",
    ]
    for ax, joint, foot in (
        (fig.axes[1], "l_front_knee_pitch", "HFL"),
        (fig.axes[7], "l_back_knee_pitch", "HBL"),
    ):
        a, b = STANCES[foot]
        expected = np.degrees(kinetic["joint_angle"].sel(joint=joint)[a : b + 1])
        np.testing.assert_allclose(ax.lines[0].get_ydata(), expected)
    assert "flexion +" in fig.axes[1].get_title()  # fore knee limits [0, 180°]
    assert "flexion −" in fig.axes[7].get_title()  # hind knee limits [-180°, 0]


def _limit_lines(ax: Axes) -> list[float]:
    return sorted(
        float(line.get_ydata()[0]) for line in ax.lines if line.get_gid() == "joint-limit"
    )


def test_plot_joint_kinetics_marks_joint_limits(kinetic: xr.Dataset) -> None:
    ds = kinetic.copy(deep=True)
    a, b = STANCES["HFL"]
    ds["joint_angle"].loc[{"joint": "l_front_ankle_pitch"}][a : a + 3] = np.pi / 4  # on its limit
    fig = plot_joint_kinetics(ds)
    ankle = fig.axes[2]  # fore ankle angles
    assert "limits −135° to 45°" in ankle.get_title()
    np.testing.assert_allclose(_limit_lines(ankle), [-135.0, 45.0])
    assert ankle.get_ylim()[1] > 45.0  # the limit near the curves is in view
    rings = [line for line in ankle.lines if line.get_gid() == "at-limit"]
    assert len(rings) == 1  # the left ankle only
    np.testing.assert_allclose(rings[0].get_xdata(), 100.0 * np.arange(3) / (b - a))
    np.testing.assert_allclose(rings[0].get_ydata(), 45.0)
    np.testing.assert_allclose(_limit_lines(fig.axes[1]), [0.0, 180.0])  # fore knee
    shoulder = fig.axes[0]
    np.testing.assert_allclose(_limit_lines(shoulder), [-135.0, 135.0])
    assert shoulder.get_ylim()[1] < 135.0  # far from the curves: listed, left out of view
    assert not any(line.get_gid() == "at-limit" for line in shoulder.lines)
    legend = fig.legends[0]
    labels = [t.get_text() for t in legend.get_texts()]
    assert "joint limit" in labels and "at a limit (within 0.5°) or past it" in labels
    sign = legend.get_title().get_text().replace("\n", " ")
    assert "positive angles swing the lower segment forward (towards the head)" in sign
    for ax in fig.axes[3:6]:  # torques: no limit lines
        assert not _limit_lines(ax)


def test_plot_joint_kinetics_without_joint_limits(kinetic: xr.Dataset) -> None:
    old = kinetic.copy()
    old.attrs = {
        k: v for k, v in kinetic.attrs.items() if k not in ("joint_limits", "joint_positive")
    }
    fig = plot_joint_kinetics(old)
    assert len(fig.axes) == 12
    assert not any(_limit_lines(ax) for ax in fig.axes)
    assert not any("limits" in ax.get_title() for ax in fig.axes)
    legend = fig.legends[0]
    assert "joint limit" not in [t.get_text() for t in legend.get_texts()]
    sign = legend.get_title().get_text().replace("\n", " ")
    assert "positive torques act to increase the angle" in sign


def test_skeleton_attrs_joint_limits_and_signs() -> None:
    skeleton = load_skeleton("cheetah")
    attrs = skeleton_attrs(skeleton)
    limits = attrs["joint_limits"]
    assert list(limits) == skeleton.joint_angle_names
    np.testing.assert_allclose(limits["l_front_ankle_pitch"], [-0.75 * np.pi, np.pi / 4])
    np.testing.assert_allclose(limits["r_back_knee_pitch"], [-np.pi, 0.0])
    positive = attrs["joint_positive"]
    # legs hang along -z and turn about y; the model faces -x: positive swings them forward
    legs = [n for n in skeleton.joint_angle_names if "knee" in n or "ankle" in n or "hip" in n]
    assert legs and all(positive[n] == "forward" for n in legs)
    assert positive["spine_pitch"] == "up" and positive["tail_base_pitch"] == "down"
    assert positive["spine_yaw"] == "left" and "spine_roll" not in positive


def test_plot_joint_kinetics_with_true_torques(kinetic: xr.Dataset) -> None:
    truth = kinetic["torque"] * 1.5
    fig = plot_joint_kinetics(kinetic, truth)
    torque_ax = fig.axes[3]  # fore shoulder: the estimate and the truth of each limb
    estimate, known = torque_ax.lines[0], torque_ax.lines[1]
    assert known.get_linestyle() == "--"
    np.testing.assert_allclose(known.get_ydata(), 1.5 * estimate.get_ydata())
    assert "true torque" in [t.get_text() for t in fig.legends[0].get_texts()]
    assert not any(line.get_linestyle() == "--" for line in fig.axes[0].lines)  # angles: none


def test_write_report_with_synthetic_truth(tmp_path: Path, kinetic: xr.Dataset) -> None:
    truth = xr.Dataset({"grf": kinetic["grf"] * 0.9, "torque": kinetic["torque"]})
    paths = write_report(kinetic, tmp_path, formats=("png",), truth=truth)
    assert {p.name for p in paths} >= {"grf.png", "vertical_grf_bw.png", "joint_kinetics.png"}
    fig = plot_grf(kinetic, truth["grf"], "synthetic truth")
    assert "synthetic truth" in [t.get_text() for t in fig.legends[0].get_texts()]


def test_plot_joint_kinetics_kinematic(kinematic: xr.Dataset) -> None:
    fig = plot_joint_kinetics(kinematic)
    assert len(fig.axes) == 6  # angles only
    assert_labelled(fig)
    assert fig.axes[0].get_xlabel() == "Time (ms)"


def test_plot_joint_kinetics_other_animal(kinetic: xr.Dataset) -> None:
    ds = kinetic.sel(joint=[j for j in kinetic["joint"].values if "ankle" not in j])
    fig = plot_joint_kinetics(ds)
    assert len(fig.axes) == 12
    assert not fig.axes[2].lines  # fore ankle panel is empty but present
    assert fig.axes[2].texts


def test_plot_joint_kinetics_four_panels_in_one_row(kinetic: xr.Dataset) -> None:
    ds = kinetic.copy()
    ds.attrs = dict(kinetic.attrs)
    ds.attrs["joint_panels"] = [
        p for p in kinetic.attrs["joint_panels"] if "knee" not in p["title"]
    ]
    fig = plot_joint_kinetics(ds)
    assert len(fig.axes) == 8
    assert fig.axes[4].get_ylabel() == "Joint torque (N m)"
    ds.attrs["joint_panels"] = kinetic.attrs["joint_panels"][:5]  # rows of 3 and 2
    fig = plot_joint_kinetics(ds)
    assert len(fig.axes) == 10


def test_plot_reprojection(kinetic: xr.Dataset) -> None:
    fig = plot_reprojection(kinetic)
    assert len(fig.axes) == 2
    assert_labelled(fig)
    assert "frame 115" in fig.get_suptitle()
    for ax in fig.axes:
        assert ax.get_xlabel() == "u (px)" and ax.get_ylabel() == "v (px)"
        bottom, top = ax.get_ylim()
        assert bottom > top  # image coordinates: v grows downwards
        assert ax.get_aspect() == 1.0
        assert len(ax.patches) == 1  # image rectangle
        assert ax.patches[0].get_width() == 1280
    fig = plot_reprojection(kinetic, frame=100)
    assert "frame 100" in fig.get_suptitle()
    with pytest.raises(ValueError, match="frame 5"):
        plot_reprojection(kinetic, frame=5)


def test_plot_reprojection_other_animal(kinetic: xr.Dataset) -> None:
    ds = kinetic.isel(keypoint=[0, 3, 4]).assign_coords(keypoint=["snout", "neck_base", "spine"])
    fig = plot_reprojection(ds)
    # only neck_base-spine remains of the stick figure (plus the points and residual lines)
    assert len(fig.axes) == 2


def test_plot_reprojection_without_model_segments_draws_markers_only(kinetic: xr.Dataset) -> None:
    bare = kinetic.copy()
    bare.attrs = {k: v for k, v in kinetic.attrs.items() if k != "segments"}
    with_lines, without = (len(plot_reprojection(ds).axes[0].lines) for ds in (kinetic, bare))
    assert with_lines - without == 24  # the cheetah's segments, in the main panel


def test_reprojection_used_detections_are_those_the_fit_used(kinetic: xr.Dataset) -> None:
    ds = kinetic.copy(deep=True)
    at = {"frame": 115, "view": "cam1"}
    ds["likelihood"].loc[at] = 0.9
    ds["likelihood"].loc[{**at, "keypoint": "nose"}] = 0.5  # at the threshold: not used
    title = plot_reprojection(ds, frame=115).axes[0].get_title()
    assert f"{len(ds['keypoint']) - 1} used, 1 rejected" in title
    errors = reprojection_errors(ds)
    lik = ds["likelihood"].sel(view="cam1").to_numpy()
    assert errors["cam1"].size == int((lik > 0.5).sum())


def test_figures_without_model_attrs(tmp_path: Path, kinetic: xr.Dataset) -> None:
    bare = kinetic.copy()
    bare.attrs = {
        k: v
        for k, v in kinetic.attrs.items()
        if k not in ("segments", "foot_titles", "joint_panels", "pck_head_markers")
    }
    assert [ax.get_title() for ax in plot_grf(bare).axes] == FEET  # titles: the foot names
    with pytest.raises(ValueError, match="joint panels"):
        plot_joint_kinetics(bare)
    paths = write_report(bare, tmp_path, formats=("png",))
    assert "joint_kinetics.png" not in [p.name for p in paths]
    assert "stick_figures.png" in [p.name for p in paths]


def test_plot_stick_figures(kinetic: xr.Dataset, kinematic: xr.Dataset) -> None:
    from wildmotion.viz.estimate import plot_stick_figures

    fig = plot_stick_figures(kinetic, n_poses=5)
    assert_labelled(fig)
    side, top = fig.axes
    assert side.get_aspect() == top.get_aspect() == 1.0  # to scale
    picks = np.round(np.linspace(0, N_FRAMES - 1, 5)).astype(int)
    down = (kinetic["contact"].to_numpy()[picks] > 0) & np.isfinite(kinetic["grf"][picks, :, 2])
    arrows = [
        c for c in side.get_children() if getattr(c, "get_gid", lambda: None)() == "grf_arrow"
    ]
    assert len(arrows) == int(down.sum()) > 0  # one arrow per foot in contact at a drawn frame
    # an arrow starts at the contact point and rises by 0.25 m per body weight of Fz
    i, f = next((i, f) for i in range(5) for f in range(4) if down[i, f])
    force = kinetic["grf"].to_numpy()[picks[i], f] / BODY_WEIGHT
    first = arrows[0]
    (x0, z0), (x1, z1) = first.xyann, first.xy
    assert z0 == pytest.approx(kinetic["foot_position"].to_numpy()[picks[i], f, 2])
    assert z1 - z0 == pytest.approx(0.25 * force[2])
    assert x1 - x0 == pytest.approx(-0.25 * force[0])  # the animal runs along -x
    labels = [t.get_text() for t in side.texts]
    assert any("frame 100" in t for t in labels) and any("frame 129" in t for t in labels)
    still = plot_stick_figures(kinematic)  # no forces: no arrows, still both views
    assert len(still.axes) == 2
    assert not [
        c
        for c in still.axes[0].get_children()
        if getattr(c, "get_gid", lambda: None)() == "grf_arrow"
    ]


def test_reprojection_errors(kinetic: xr.Dataset) -> None:
    errors = reprojection_errors(kinetic)
    assert list(errors) == ["cam1", "cam2"]
    lik = kinetic["likelihood"].sel(view="cam1").to_numpy()
    assert errors["cam1"].size == int((lik >= 0.5).sum())
    fig = plot_reprojection_errors(kinetic)
    assert len(fig.axes) == 1
    assert fig.axes[0].get_ylabel() == "Reprojection error (px)"
    assert fig.axes[0].get_xlabel() == "Camera"


def test_write_report(tmp_path: Path, kinetic: xr.Dataset) -> None:
    out = tmp_path / "report"
    paths = write_report(kinetic, out, force_plates=make_plates(kinetic))
    names = sorted(p.name for p in paths)
    stems = [
        "contact_timing",
        "grf",
        "joint_kinetics",
        "reprojection_errors",
        "reprojection_frame115",
        "stick_figures",
        "vertical_grf_bw",
    ]
    figures = [f"{s}.{f}" for s in stems for f in ("png", "pdf")]
    assert names == sorted([*figures, "contact_timing.csv"])  # with plates and contacts
    for path in paths:
        assert path.is_file() and path.stat().st_size > (100 if path.suffix == ".csv" else 1000)
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert paths[1].read_bytes()[:5] == b"%PDF-"
    assert sorted(p.name for p in out.iterdir()) == names  # no temporary files left


def test_write_report_kinematic(tmp_path: Path, kinematic: xr.Dataset) -> None:
    paths = write_report(kinematic, tmp_path, frame=103, formats=("png",))
    assert sorted(p.name for p in paths) == [
        "joint_kinetics.png",
        "reprojection_errors.png",
        "reprojection_frame103.png",
        "stick_figures.png",
    ]
    assert all(p.stat().st_size > 1000 for p in paths)


# --- camera layout (top view) ------------------------------------------------------------


def looking_camera(name: str, centre: tuple[float, float, float], forward: np.ndarray) -> Camera:
    """A pinhole camera at ``centre`` with its optical axis along ``forward`` (x right, y down)."""
    f = np.asarray(forward, dtype=float)
    f /= np.linalg.norm(f)
    up = np.array([0.0, 0.0, 1.0]) if abs(f[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
    right = np.cross(f, up)
    right /= np.linalg.norm(right)
    rotation = np.stack([right, np.cross(f, right), f])
    c = np.asarray(centre, dtype=float)
    k = [[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]]
    return Camera(name, "pinhole", k, np.zeros(5), rotation, -rotation @ c, (1280, 720))


def layout_rig() -> CameraRig:
    return CameraRig(
        [
            side_camera("north", 1.0),  # at y = +5, looks along -y
            side_camera("south", -1.0),  # at y = -5, looks along +y
            looking_camera("west_tilted", (-6.0, 0.0, 3.0), np.array([1.0, 0.0, -1.0])),
            looking_camera("overhead", (0.0, 0.0, 8.0), np.array([0.0, 0.0, -1.0])),
        ]
    )


def layout_quiver(fig: Figure):
    (ax,) = fig.axes
    (quiver,) = [c for c in ax.collections if c.get_gid() == "viewing_direction"]
    return ax, quiver


def test_camera_layout_arrows_point_along_optical_axes() -> None:
    rig = layout_rig()
    fig = plot_camera_layout(rig)
    ax, quiver = layout_quiver(fig)
    np.testing.assert_allclose(quiver.get_offsets(), [[0, 5], [0, -5], [-6, 0], [0, 0]], atol=1e-9)
    uv = np.column_stack([quiver.U, quiver.V])
    length = np.linalg.norm(uv[0])
    assert length > 0
    np.testing.assert_allclose(uv[0] / length, [0.0, -1.0], atol=1e-9)  # north looks south
    np.testing.assert_allclose(uv[1] / length, [0.0, 1.0], atol=1e-9)  # south looks north
    # 45 deg down along +x: the projected arrow is cos(45 deg) as long
    np.testing.assert_allclose(uv[2] / length, [np.sqrt(0.5), 0.0], atol=1e-9)
    np.testing.assert_allclose(uv[3], [0.0, 0.0], atol=1e-9)  # looking straight down
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "y (m)"
    assert ax.get_aspect() == 1.0
    assert "top view" in ax.get_title()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("viewing direction" in t for t in labels)
    names = [t.get_text().split("\n")[0] for t in ax.texts]
    assert names == rig.names


def test_camera_layout_fov_wedges() -> None:
    rig = layout_rig()
    ax, _ = layout_quiver(plot_camera_layout(rig))
    wedges = [p for p in ax.patches if p.get_xy().shape[0] > 3]
    assert len(wedges) == 3  # none for the overhead camera
    north = wedges[0].get_xy()
    apex, rim = north[0], north[1:-1]
    np.testing.assert_allclose(apex, [0.0, 5.0], atol=1e-9)
    assert np.all(rim[:, 1] < 5.0)  # the wedge opens towards -y
    angles = np.degrees(np.arctan2(rim[:, 0] - apex[0], -(rim[:, 1] - apex[1])))
    # horizontal field of view of side_camera: 2 atan(640 / 1500)
    assert np.ptp(angles) == pytest.approx(2 * np.degrees(np.arctan(640 / 1500)), abs=1e-6)
    ax2, _ = layout_quiver(plot_camera_layout(rig, fov=False))
    assert not [p for p in ax2.patches if p.get_xy().shape[0] > 3]


def test_camera_layout_path_and_origin(kinematic: xr.Dataset) -> None:
    path = keypoint_centroid_track(kinematic)
    assert path.shape == (N_FRAMES, 3)
    expected = kinematic["position"].mean("keypoint").to_numpy()
    np.testing.assert_allclose(path, expected, atol=1e-12)
    path[3] = np.nan
    fig = Figure()
    ax = fig.add_subplot()
    assert plot_camera_layout(layout_rig(), ax=ax, path_xyz=path) is fig
    lines = [ln for ln in ax.lines if len(ln.get_xdata()) > 1]
    (track,) = lines
    assert len(track.get_xdata()) == N_FRAMES - 1  # the NaN row is skipped
    np.testing.assert_allclose(track.get_xdata()[0], path[0, 0])
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "animal path (keypoint centroid)" in labels and "world origin" in labels
    origin = [ln for ln in ax.lines if ln.get_marker() == "+"]
    assert len(origin) == 1 and origin[0].get_xdata()[0] == 0.0


def test_keypoint_centroid_track_nan() -> None:
    pos = np.ones((3, 2, 3))
    pos[0, 0] = np.nan
    pos[1] = np.nan
    pos[2, 1] = 3.0
    ds = xr.Dataset({"position": (("frame", "keypoint", "space"), pos)})
    np.testing.assert_allclose(
        keypoint_centroid_track(ds), [[1, 1, 1], [np.nan] * 3, [2, 2, 2]], equal_nan=True
    )


def test_write_camera_layout(tmp_path: Path) -> None:
    out = write_camera_layout(layout_rig(), tmp_path / "rep")
    assert out == tmp_path / "rep" / "camera_layout.png"
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 1000


def test_report_command_draws_the_fitted_trials_force_plates(
    tmp_path: Path, kinetic: xr.Dataset
) -> None:
    import pandas as pd
    from typer.testing import CliRunner

    from wildmotion.cli.main import app
    from wildmotion.io.estimate import write_estimate

    trial = tmp_path / "trial"
    (trial / "force_plates").mkdir(parents=True)
    plates = make_plates(kinetic)
    table = {"frame": plates["frame"].to_numpy()}
    for foot in FEET:
        for axis in "xyz":
            table[f"{foot}_F{axis}_N"] = plates.sel(foot=foot, space=axis).to_numpy()
    pd.DataFrame(table).to_csv(trial / "force_plates" / "grf.csv", index=False)
    write_estimate(kinetic.assign_attrs(trial_path=str(trial)), tmp_path / "estimate.nc")
    command = ["report", str(tmp_path / "estimate.nc"), "--out", str(tmp_path / "figures")]

    result = CliRunner().invoke(app, command)
    assert result.exit_code == 0, result.output
    assert "force plates" in result.output and (tmp_path / "figures" / "grf.png").is_file()
    # the trial's table is really read: a broken one is an error that names it
    (trial / "force_plates" / "grf.csv").write_text("time\n0.1\n")
    result = CliRunner().invoke(app, command)
    assert result.exit_code == 1 and "grf.csv" in result.output


def test_report_command_draws_a_synthetic_trials_truth(tmp_path: Path, kinetic: xr.Dataset) -> None:
    from typer.testing import CliRunner

    from wildmotion.cli.main import app
    from wildmotion.io.estimate import write_estimate

    trial = tmp_path / "trial"
    (trial / "truth").mkdir(parents=True)
    np.savez(
        trial / "truth" / "kinetics.npz",
        grf_N=kinetic["grf"].transpose("frame", "foot", "space").to_numpy(),
        torque_Nm=kinetic["torque"].transpose("frame", "joint").to_numpy(),
        joint_names=np.array([str(j) for j in kinetic["joint"].values]),
        foot_names=np.array([str(f) for f in kinetic["foot"].values]),
        frames=kinetic["frame"].to_numpy(),
        body_weight_N=np.float64(BODY_WEIGHT),
        sim_fps=np.float64(1000.0),
    )
    write_estimate(kinetic.assign_attrs(trial_path=str(trial)), tmp_path / "estimate.nc")
    command = ["report", str(tmp_path / "estimate.nc"), "--out", str(tmp_path / "figures")]
    result = CliRunner().invoke(app, command)
    assert result.exit_code == 0, result.output
    assert "kinetic truth" in result.output
    assert (tmp_path / "figures" / "joint_kinetics.png").is_file()
