"""Calibration targets: checkerboards, ChArUco boards and hand-labelled planar targets.

Boards are described by short strings, as given on the command line::

    checkerboard:COLSxROWS:SQUARE              e.g. checkerboard:9x6:0.04
    charuco:COLSxROWS:SQUARE:MARKER[:DICT]     e.g. charuco:7x5:0.04:0.03:DICT_4X4_50

For a checkerboard ``COLS x ROWS`` counts the *inner* corners (as OpenCV's
``patternSize``); for a ChArUco board it counts the *squares* (as ``cv2.aruco.CharucoBoard``).
Lengths are in metres. Each board has a frame of its own: ``x`` along the columns, ``y``
along the rows (downwards in the board texture) and ``z = x × y`` into the board, so that a
camera facing the printed side with the board upright sees it with ``R = I``.

A hand-labelled planar target is a small TOML file naming points on a plane, in metres::

    name = "wall"            # optional
    [points]
    A = [0.0, 0.0]
    B = [1.2, 0.0]
    C = [1.2, 0.8]
    D = [0.0, 0.8]
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from wildmotion.errors import CalibrationError

#: Fewest ChArUco corners accepted in one view.
MIN_CHARUCO_CORNERS = 6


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
        if not (np.isfinite(self.square) and self.square > 0):
            raise CalibrationError(f"checkerboard square size must be > 0 m, got {self.square}")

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
        if not (np.isfinite(self.square) and self.square > 0):
            raise CalibrationError(f"ChArUco square size must be > 0 m, got {self.square}")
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
        If the description is malformed.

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


@dataclass(frozen=True)
class PlanarTarget:
    """Named points on a plane (metres), for calibration from hand-labelled images.

    Attributes
    ----------
    names : tuple of str
        Point names, in file order; a point's id is its index here.
    points : numpy.ndarray
        ``(n, 2)`` plane coordinates (m).
    name : str
        Target name.
    """

    names: tuple[str, ...]
    points: np.ndarray
    name: str = "target"

    kind = "target"
    orientation_is_unique = True

    @property
    def n_points(self) -> int:
        """Number of points."""
        return len(self.names)

    def object_points(self) -> np.ndarray:
        """Points in the target frame, ``(n, 3)`` metres (``z = 0``)."""
        return np.column_stack([self.points, np.zeros(len(self.names))])

    def index(self, name: str) -> int:
        """Id of the point called ``name``."""
        return self.names.index(name)


def read_target(path: Path) -> PlanarTarget:
    """Read a planar target file (TOML: ``[points]`` of ``NAME = [x, y]`` in metres).

    Parameters
    ----------
    path : pathlib.Path
        Target file; see the module docstring.

    Returns
    -------
    PlanarTarget
        The target.

    Raises
    ------
    CalibrationError
        If the file is missing or malformed, has fewer than 4 points, or its points are
        collinear.

    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError as err:
        raise CalibrationError(f"{path}: target file not found") from err
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise CalibrationError(f"{path}: malformed TOML: {err}") from err
    table = data.get("points")
    if not isinstance(table, dict) or not table:
        raise CalibrationError(
            f"{path}: expected a [points] table of NAME = [x, y] (metres on the target plane)"
        )
    names, coords = [], []
    for key, value in table.items():
        ok = (
            isinstance(value, list)
            and len(value) in (2, 3)
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        )
        if not ok or (len(value) == 3 and value[2] != 0):
            raise CalibrationError(
                f"{path}: point {key!r}: expected [x, y] in metres on the plane, got {value!r}"
            )
        names.append(str(key))
        coords.append([float(value[0]), float(value[1])])
    points = np.asarray(coords, dtype=float)
    if not np.all(np.isfinite(points)):
        raise CalibrationError(f"{path}: point coordinates must be finite")
    if len(names) < 4:
        raise CalibrationError(f"{path}: a planar target needs at least 4 points, got {names}")
    if _is_collinear(points):
        raise CalibrationError(f"{path}: the target points are collinear; they must span a plane")
    name = data.get("name", path.stem)
    return PlanarTarget(tuple(names), points, str(name))


def _is_collinear(points: np.ndarray, rel_tol: float = 1e-3) -> bool:
    """True if 2D points lie (nearly) on one line, relative to their extent."""
    centred = np.asarray(points, dtype=float) - np.mean(points, axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    return bool(s.size < 2 or s[0] == 0 or s[1] / s[0] < rel_tol)
