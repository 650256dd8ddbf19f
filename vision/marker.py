"""The ArUco marker on the robot's top plate: image, texture file and geometry.

Convention (used by :mod:`vision.scene` and :mod:`vision.estimator`): the marker
frame M coincides with the robot body frame B in x and y (the marker is centred
on the body, x forward, y left) and lies on the top plate. Seen from above with
the robot's +x pointing up the page, the marker reads upright: the top edge of
the marker image (its row 0) faces the robot's +x, its left edge faces +y.
The four corners that ``cv2.aruco`` returns (TL, TR, BR, BL, clockwise as seen
from above) are therefore, in the body frame, with ``s = side_m / 2``::

    TL = (+s, +s)   TR = (+s, -s)   BR = (-s, -s)   BL = (-s, +s)

``side_m`` is the side of the black square (the part the detector measures);
the white quiet zone around it (``quiet_zone_cells`` cells wide) is part of
the texture, so the rendered marker is ``total_side_m`` wide.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import cv2
import numpy as np

from systems.model.files import atomic_path
from systems.model.validation import check

#: Prefix of the predefined dictionary names in ``cv2.aruco``.
_ARUCO_PREFIX = "DICT_"


@cache
def aruco_dictionary_names() -> tuple[str, ...]:
    """Names of the predefined ``cv2.aruco`` dictionaries (``DICT_4X4_50``,
    ...), listed once (listing ``cv2.aruco`` takes 15 us, and the estimator
    reads :attr:`MarkerConfig.cells` every frame)."""
    return tuple(
        sorted(
            name
            for name in dir(cv2.aruco)
            if name.startswith(_ARUCO_PREFIX)
            and isinstance(getattr(cv2.aruco, name), int)
        )
    )


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The predefined ``cv2.aruco`` dictionary called ``name``."""
    if name not in aruco_dictionary_names():
        raise ValueError(
            f"MarkerConfig.dictionary: unknown ArUco dictionary {name!r}; "
            f"choose one of {', '.join(aruco_dictionary_names())}"
        )
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


@dataclass(frozen=True)
class MarkerConfig:
    """The marker: ArUco dictionary and id, size and texture resolution.

    - ``dictionary``, ``marker_id``: which ArUco marker (``cv2.aruco`` names).
    - ``side_m``: side of the black square [m] (what the detector measures).
      The default, 0.28 m, is the largest that fits the 0.38 m wide top
      plate with its one-cell quiet zone (0.373 m): 31 px and 5.2 px per
      cell with the default camera, which keeps the marker readable under
      about 1.8 px of Gaussian blur (a 0.20 m marker, 3.7 px per cell, is
      lost beyond about 1.2 px; vision/README.md).
    - ``quiet_zone_cells``: white border around it, in marker cells (>= 1; the
      robot body around the marker is dark, so the detector needs it).
    - ``cell_px``: texture pixels per marker cell. The default camera images
      a cell with about 5 pixels; a texture of 4 px per cell is magnified, so
      the renderer's bilinear texture filter draws the edges as ramps that
      carry their sub-pixel position (a finer texture is minified and comes
      out aliased, which costs corner accuracy).
    - ``thickness_m``: thickness of the marker plate [m] on the top plate.
    - ``texture_dir``: where the PNG texture goes (default: a cache folder in
      the system temp directory; the file name encodes the content).
    """

    dictionary: str = "DICT_4X4_50"
    marker_id: int = 0
    side_m: float = 0.28
    quiet_zone_cells: int = 1
    cell_px: int = 4
    thickness_m: float = 0.002
    texture_dir: str | None = None

    def __post_init__(self):
        dictionary = aruco_dictionary(self.dictionary)
        count = dictionary.bytesList.shape[0]

        def integer_in(lo, hi):
            return lambda v: isinstance(v, (int, np.integer)) and lo <= v <= hi

        check(
            "MarkerConfig.marker_id",
            self.marker_id,
            f"an integer in [0, {count}) for {self.dictionary}",
            integer_in(0, count - 1),
        )
        check(
            "MarkerConfig.side_m",
            self.side_m,
            "in [0.01, 1.0] m",
            lambda v: 0.01 <= v <= 1.0,
        )
        check(
            "MarkerConfig.quiet_zone_cells",
            self.quiet_zone_cells,
            "an integer in [1, 10]",
            integer_in(1, 10),
        )
        check(
            "MarkerConfig.cell_px",
            self.cell_px,
            "an integer in [1, 256]",
            integer_in(1, 256),
        )
        check(
            "MarkerConfig.thickness_m",
            self.thickness_m,
            "in (0, 0.05] m",
            lambda v: 0.0 < v <= 0.05,
        )

    @property
    def cells(self) -> int:
        """Cells across the black square: the data bits plus the one-cell border."""
        return aruco_dictionary(self.dictionary).markerSize + 2

    @property
    def cell_m(self) -> float:
        return self.side_m / self.cells

    @property
    def total_side_m(self) -> float:
        """Side of the textured plate: the black square plus the quiet zone."""
        return self.side_m + 2 * self.quiet_zone_cells * self.cell_m

    def corners_body(self) -> np.ndarray:
        """(4, 2) corners TL, TR, BR, BL of the black square in the body frame [m]."""
        s = 0.5 * self.side_m
        return np.array([[s, s], [s, -s], [-s, -s], [-s, s]])


def marker_image(config: MarkerConfig) -> np.ndarray:
    """Grey-scale (uint8) marker image with its white quiet zone, upright.

    The black square spans ``cells * cell_px`` pixels, the quiet zone
    ``quiet_zone_cells * cell_px`` on each side.
    """
    dictionary = aruco_dictionary(config.dictionary)
    image = cv2.aruco.generateImageMarker(
        dictionary, int(config.marker_id), config.cells * config.cell_px, borderBits=1
    )
    border = config.quiet_zone_cells * config.cell_px
    return cv2.copyMakeBorder(
        image, border, border, border, border, cv2.BORDER_CONSTANT, value=255
    )


def write_marker_texture(
    config: MarkerConfig, directory: str | os.PathLike | None = None
) -> Path:
    """Write the marker image as an RGB PNG texture and return its path.

    The file name carries a hash of the image, so concurrent writers of the
    same marker agree and a changed marker never reuses a stale file. The
    write goes through a temporary file and an atomic rename.
    """
    image = marker_image(config)
    folder = Path(
        directory
        or config.texture_dir
        or Path(tempfile.gettempdir()) / "mecanum_ftc_markers"
    )
    folder.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha1(image.tobytes() + str(image.shape).encode()).hexdigest()[:12]
    path = folder / f"{config.dictionary}_id{int(config.marker_id)}_{digest}.png"
    if not path.exists():
        rgb = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        with atomic_path(path, suffix=".png") as tmp:
            if not cv2.imwrite(tmp, rgb):
                raise OSError(f"could not write the marker texture {tmp}")
    return path
