"""Calibration targets: checkerboards, ChArUco boards and hand-labelled planar targets.

Boards are described by short strings, as given on the command line::

    checkerboard:COLSxROWS:SQUARE              e.g. checkerboard:9x6:0.04
    charuco:COLSxROWS:SQUARE:MARKER[:DICT]     e.g. charuco:7x5:0.04:0.03:DICT_4X4_50

For a checkerboard ``COLS x ROWS`` counts the *inner* corners (as OpenCV's
``patternSize``); for a ChArUco board it counts the *squares* (as ``cv2.aruco.CharucoBoard``).
Lengths are in metres (a square or marker over :data:`MAX_SQUARE_M`, e.g. ``60`` meant as
60 mm, is refused). Each board has a frame of its own: ``x`` along the columns, ``y``
along the rows (downwards in the board texture) and ``z = x × y`` into the board, so that a
camera facing the printed side with the board upright sees it with ``R = I``.

A hand-labelled planar target (:class:`~wildmotion.model.targets.PlanarTarget`) is read from a
small TOML file by :func:`wildmotion.io.targets.read_target`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from wildmotion.errors import CalibrationError
from wildmotion.model.targets import PlanarTarget

__all__ = [
    "MIN_CHARUCO_CORNERS",
    "Board",
    "BoardTexture",
    "CharucoBoard",
    "Checkerboard",
    "PlanarTarget",
    "parse_board",
]

#: Fewest ChArUco corners accepted in one view.
MIN_CHARUCO_CORNERS = 6
#: Largest square or marker side accepted (m): a larger number is a length in mm or cm.
MAX_SQUARE_M = 1.0


def _check_metres(kind: str, what: str, value: float) -> None:
    """Refuse a board length that is no plausible number of metres, saying what it may be."""
    if not (np.isfinite(value) and value > 0):
        raise CalibrationError(f"{kind} {what} size must be > 0 m, got {value:g}")
    if value <= MAX_SQUARE_M:
        return
    guess = f"for {value:g} mm give {value / 1000:g}"
    if value / 100 <= MAX_SQUARE_M:
        guess += f" (for {value:g} cm, {value / 100:g})"
    raise CalibrationError(
        f"{kind} {what} size {value:g} m is implausible: board lengths are in metres "
        f"(at most {MAX_SQUARE_M:g} m); {guess}"
    )


@dataclass(frozen=True)
class BoardTexture:
    """A board drawn as an 8-bit grey image, with its placement in the board frame.

    Attributes
    ----------
    image : numpy.ndarray
        ``(height, width)`` uint8 texture, the printed side of the board.
    pixels_per_metre : float
        Texture pixels per metre of board.
    origin : tuple of float
        Continuous texture coordinates ``(u, v)`` of the board-frame origin; pixel ``i``
        spans ``[i, i + 1)``. A board point ``(x, y)`` lies at
        ``origin + pixels_per_metre * (x, y)``.
    """

    image: np.ndarray
    pixels_per_metre: float
    origin: tuple[float, float]

    def outline(self) -> np.ndarray:
        """Corners of the whole printed sheet in the board frame, ``(4, 3)`` metres."""
        h, w = self.image.shape[:2]
        u = np.array([0.0, w, w, 0.0])
        v = np.array([0.0, 0.0, h, h])
        x = (u - self.origin[0]) / self.pixels_per_metre
        y = (v - self.origin[1]) / self.pixels_per_metre
        return np.stack([x, y, np.zeros(4)], axis=1)


@dataclass(frozen=True)
class Checkerboard:
    """A checkerboard with ``cols x rows`` inner corners and square side ``square`` (m).

    Corner ``k`` lies at ``((k % cols) * square, (k // cols) * square, 0)``: the order of
    ``cv2.findChessboardCorners`` with ``patternSize = (cols, rows)``.
    """

    cols: int
    rows: int
    square: float

    kind = "checkerboard"

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2:
            raise CalibrationError(
                f"checkerboard needs at least 2x2 inner corners, got {self.cols}x{self.rows}"
            )
        _check_metres("checkerboard", "square", self.square)

    @property
    def n_points(self) -> int:
        """Number of inner corners."""
        return self.cols * self.rows

    @property
    def orientation_is_unique(self) -> bool:
        """True if a detection can be told from the board turned by 180 degrees.

        That takes one odd and one even count of inner corners (e.g. 9x6): the squares next
        to the first and the last corner then differ in colour.
        """
        return (self.cols + self.rows) % 2 == 1

    def object_points(self) -> np.ndarray:
        """Inner corners in the board frame, ``(cols * rows, 3)`` metres."""
        j, i = np.divmod(np.arange(self.n_points), self.cols)
        return np.stack([i * self.square, j * self.square, np.zeros(self.n_points)], axis=1)

    def texture(self, pixels_per_square: int = 64, margin_squares: float = 1.0) -> BoardTexture:
        """Draw the board: ``(cols + 1) x (rows + 1)`` squares in a white margin.

        The top-left square is black, so the square inside the first corner's quad (corners
        0, 1, cols, cols + 1) is black too.
        """
        p = int(pixels_per_square)
        m = int(round(margin_squares * p))
        nx, ny = self.cols + 1, self.rows + 1
        jj, ii = np.mgrid[0:ny, 0:nx]
        squares = np.where((ii + jj) % 2 == 0, 0, 255).astype(np.uint8)
        board = np.kron(squares, np.ones((p, p), dtype=np.uint8))
        image = np.full((ny * p + 2 * m, nx * p + 2 * m), 255, dtype=np.uint8)
        image[m : m + ny * p, m : m + nx * p] = board
        return BoardTexture(image, p / self.square, (m + p, m + p))

    def __str__(self) -> str:
        return f"checkerboard:{self.cols}x{self.rows}:{self.square:g}"


@dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board of ``cols x rows`` squares with ArUco markers in the white squares.

    Its corners are the ``(cols - 1) * (rows - 1)`` inner chessboard corners, identified
    by ``id`` (row-major, as ``cv2.aruco.CharucoBoard.getChessboardCorners``); the board
    frame's origin is the outer top-left corner of the squares.
    """

    cols: int
    rows: int
    square: float
    marker: float
    dictionary: str = "DICT_4X4_50"
    _board: Any = field(default=None, init=False, repr=False, compare=False)

    kind = "charuco"

    def __post_init__(self) -> None:
        if self.cols < 3 or self.rows < 3:
            raise CalibrationError(
                f"ChArUco board needs at least 3x3 squares, got {self.cols}x{self.rows}"
            )
        _check_metres("ChArUco", "square", self.square)
        _check_metres("ChArUco", "marker", self.marker)
        if not (0 < self.marker < self.square):
            raise CalibrationError(
                f"ChArUco marker size must be > 0 and smaller than the square "
                f"({self.square:g} m), got {self.marker:g}"
            )
        code = getattr(cv2.aruco, self.dictionary, None)
        if not self.dictionary.startswith("DICT_") or not isinstance(code, int):
            raise CalibrationError(
                f"unknown ArUco dictionary {self.dictionary!r}; expected a cv2.aruco name "
                "such as DICT_4X4_50, DICT_5X5_100 or DICT_6X6_250"
            )
        dictionary = cv2.aruco.getPredefinedDictionary(code)
        n_markers = (self.cols * self.rows) // 2
        if n_markers > dictionary.bytesList.shape[0]:
            raise CalibrationError(
                f"ChArUco board {self.cols}x{self.rows} needs {n_markers} markers but "
                f"{self.dictionary} has only {dictionary.bytesList.shape[0]}"
            )
        board = cv2.aruco.CharucoBoard(
            (self.cols, self.rows), float(self.square), float(self.marker), dictionary
        )
        object.__setattr__(self, "_board", board)

    @property
    def n_points(self) -> int:
        """Number of ChArUco (inner chessboard) corners."""
        return (self.cols - 1) * (self.rows - 1)

    @property
    def cv_board(self) -> cv2.aruco.CharucoBoard:
        """The ``cv2.aruco.CharucoBoard``."""
        return self._board

    orientation_is_unique = True

    def object_points(self) -> np.ndarray:
        """ChArUco corners in the board frame, ``(n_points, 3)`` metres, in id order."""
        return np.asarray(self._board.getChessboardCorners(), dtype=float).reshape(-1, 3)

    def texture(self, pixels_per_square: int = 64, margin_squares: float = 0.5) -> BoardTexture:
        """Draw the board with OpenCV, in a white margin."""
        p = int(pixels_per_square)
        m = int(round(margin_squares * p))
        size = (self.cols * p + 2 * m, self.rows * p + 2 * m)
        image = self._board.generateImage(size, marginSize=m, borderBits=1)
        return BoardTexture(np.asarray(image, dtype=np.uint8), p / self.square, (m, m))

    def __str__(self) -> str:
        return f"charuco:{self.cols}x{self.rows}:{self.square:g}:{self.marker:g}:{self.dictionary}"


Board = Checkerboard | CharucoBoard

_SIZE = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


def parse_board(spec: str) -> Board:
    """Parse a board description.

    Parameters
    ----------
    spec : str
        ``checkerboard:COLSxROWS:SQUARE`` (inner corners, metres) or
        ``charuco:COLSxROWS:SQUARE:MARKER[:DICT]`` (squares, metres; default dictionary
        ``DICT_4X4_50``).

    Returns
    -------
    Checkerboard or CharucoBoard
        The board.

    Raises
    ------
    CalibrationError
        If the description is malformed, or a length is no plausible number of metres
        (over :data:`MAX_SQUARE_M`: ``checkerboard:4x7:60`` is refused, 60 mm is ``0.06``).

    """
    parts = [p.strip() for p in str(spec).split(":")]
    kind = parts[0].lower()
    usage = (
        "expected 'checkerboard:COLSxROWS:SQUARE' (e.g. checkerboard:9x6:0.04) or "
        "'charuco:COLSxROWS:SQUARE:MARKER[:DICT]' (e.g. charuco:7x5:0.04:0.03:DICT_4X4_50)"
    )
    n_fields = {"checkerboard": (3,), "chessboard": (3,), "charuco": (4, 5)}
    if kind not in n_fields or len(parts) not in n_fields[kind]:
        raise CalibrationError(f"board {spec!r}: {usage}")
    size = _SIZE.match(parts[1])
    if size is None:
        raise CalibrationError(f"board {spec!r}: size {parts[1]!r} is not COLSxROWS; {usage}")
    cols, rows = int(size.group(1)), int(size.group(2))
    try:
        lengths = [float(p) for p in parts[2:4] if p]
    except ValueError as err:
        raise CalibrationError(f"board {spec!r}: lengths must be numbers (m); {usage}") from err
    if kind in ("checkerboard", "chessboard"):
        return Checkerboard(cols, rows, lengths[0])
    if len(lengths) != 2:
        raise CalibrationError(f"board {spec!r}: {usage}")
    dictionary = parts[4].upper() if len(parts) == 5 else "DICT_4X4_50"
    return CharucoBoard(cols, rows, lengths[0], lengths[1], dictionary)
