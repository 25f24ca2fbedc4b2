from __future__ import annotations

import numpy as np
import pytest

from wildmotion.calibration import CalibrationError, CharucoBoard, Checkerboard, parse_board
from wildmotion.errors import WildmotionError
from wildmotion.io.targets import read_target


def test_parse_checkerboard():
    board = parse_board("checkerboard:9x6:0.04")
    assert isinstance(board, Checkerboard)
    assert (board.cols, board.rows, board.square) == (9, 6, 0.04)
    pts = board.object_points()
    assert pts.shape == (54, 3)
    np.testing.assert_allclose(pts[1], [0.04, 0, 0])
    np.testing.assert_allclose(pts[9], [0, 0.04, 0])
    assert board.orientation_is_unique
    assert not parse_board("checkerboard:8x6:0.04").orientation_is_unique
    assert str(board) == "checkerboard:9x6:0.04"


def test_parse_charuco():
    board = parse_board("charuco:7x5:0.04:0.03:DICT_4X4_50")
    assert isinstance(board, CharucoBoard)
    assert board.n_points == 24
    assert board.object_points().shape == (24, 3)
    assert parse_board("charuco:7x5:0.04:0.03").dictionary == "DICT_4X4_50"
    assert parse_board(str(board)) == board


def test_board_texture_places_corners():
    board = parse_board("checkerboard:9x6:0.04")
    tex = board.texture(pixels_per_square=20)
    # The square inside the first corner's quad is black, its neighbour white.
    u, v = tex.origin[0] + 10, tex.origin[1] + 10
    assert tex.image[int(v), int(u)] == 0
    assert tex.image[int(v), int(u + 20)] == 255
    outline = tex.outline()
    assert outline[:, 0].min() < 0 and outline[:, 0].max() > 8 * 0.04


@pytest.mark.parametrize(
    "spec",
    [
        "checkerboard:9x6",
        "checkerboard:9by6:0.04",
        "checkerboard:1x6:0.04",
        "checkerboard:9x6:-1",
        "charuco:7x5:0.04",
        "charuco:7x5:0.04:0.05",
        "charuco:7x5:0.04:0.03:DICT_NOPE",
        "charuco:20x20:0.04:0.03:DICT_4X4_50",
        "circles:4x11:0.02",
        "checkerboard:9x6:abc",
    ],
)
def test_bad_board_spec(spec):
    with pytest.raises(CalibrationError) as info:
        parse_board(spec)
    assert isinstance(info.value, WildmotionError) and isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    ("spec", "hint"),
    [
        ("checkerboard:4x7:60", "for 60 mm give 0.06 (for 60 cm, 0.6)"),
        ("checkerboard:9x6:2.5", "for 2.5 mm give 0.0025 (for 2.5 cm, 0.025)"),
        ("charuco:7x5:40:30", "square size 40 m"),
        ("charuco:7x5:0.04:30", "marker size 30 m"),
        ("checkerboard:9x6:250", "for 250 mm give 0.25"),
    ],
)
def test_a_board_length_in_mm_is_refused(spec, hint):
    with pytest.raises(CalibrationError) as info:
        parse_board(spec)
    text = str(info.value)
    assert "implausible: board lengths are in metres" in text and hint in text
    if "250" in spec:
        assert "cm" not in text  # 2.5 m is no plausible square either
    with pytest.raises(CalibrationError, match="in metres"):
        Checkerboard(4, 7, 60.0)


def test_a_board_of_one_metre_squares_is_accepted():
    assert parse_board("checkerboard:4x3:1").square == 1.0
    assert parse_board("charuco:5x4:0.5:0.4").marker == 0.4


def test_read_target(tmp_path):
    path = tmp_path / "target.toml"
    path.write_text(
        'name = "wall"\n[points]\nA = [0.0, 0.0]\nB = [1.2, 0.0]\nC = [1.2, 0.8]\nD = [0, 0.8]\n'
    )
    target = read_target(path)
    assert target.name == "wall"
    assert target.names == ("A", "B", "C", "D")
    np.testing.assert_allclose(target.object_points()[2], [1.2, 0.8, 0.0])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[points]\nA = [0, 0]\nB = [1, 0]\nC = [1, 1]\n", "at least 4 points"),
        ("[points]\nA = [0, 0]\nB = [1, 0]\nC = [2, 0]\nD = [3, 0]\n", "collinear"),
        ("[points]\nA = [0, 0]\nB = [1, 0]\nC = [1, 1]\nD = 'x'\n", "point 'D'"),
        ("name = 'x'\n", "[points]"),
        ("[points\n", "malformed TOML"),
    ],
)
def test_bad_target(tmp_path, text, message):
    path = tmp_path / "target.toml"
    path.write_text(text)
    with pytest.raises(CalibrationError, match=message.replace("[", r"\[")):
        read_target(path)


def test_missing_target(tmp_path):
    with pytest.raises(CalibrationError, match="not found"):
        read_target(tmp_path / "nope.toml")
