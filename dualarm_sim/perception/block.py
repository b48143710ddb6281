"""The block's pose on the table from one camera frame: its colour, its outline, and the marker stud.

1. Colour: pixels of the brick's hue (saturated, not dark) and of the marker
   stud's other hue are segmented in HSV; the brick is the one connected
   region of them of a 2x2 brick's size. None, a region cut by the image
   border, or two of them is a `VisionError` (never a guess).
2. Edges: the region's outline is fitted, to a fraction of a pixel, by the
   silhouette the camera model predicts for a brick at (x, y, yaw): the convex
   hull of the projected corners of its top face (z = block height) and its
   bottom face (z = 0, the table plane). Both faces are in the model because
   a camera 0.6 m up sees the inner side faces of a brick off its axis: at
   0.2 m out the top face's projection lies 6 mm (in the table plane) beyond
   the bottom's, and a single plane would be off by half of that.
   The position reported is the bottom face's centre on the table plane z = 0
   (the block frame of the simulation, `PhysicsCell.block_pose().xy`).
3. Yaw: the outline gives it modulo 90 deg (a square); the marker stud, the
   one at the brick's +x +y corner, picks the quarter: the marker's centre,
   its ray taken to the stud tops' plane (z = block height + stud height),
   lies at block yaw + 45 deg from the centre.

Colours come from the block model (assets/duplo/duplo.xml: classes `brick`
and `marker`); give others for a real brick (`BlockColours`).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import least_squares

from dualarm_sim.config import ASSETS_DIR, CellConfig
from dualarm_sim.errors import DualarmError
from dualarm_sim.perception.camera_model import CameraModel
from dualarm_sim.perception.outline_distance import lens, outline_distance
from dualarm_sim.task.duplo import STUD_DIAMETER, STUD_HEIGHT
from dualarm_sim.task.kinematics import wrap

BLOCK_XML = ASSETS_DIR / "duplo" / "duplo.xml"

# Segmentation, on 0..1 channels. Not by saturation: a bright light clips the lit faces towards white (the
# red top to (1, 0.46, 0.44), the yellow marker to (1, 1, 0.5)), and a tinted table is as saturated as a dim
# brick. A pixel of the brick or the marker has a hue, some chroma (max - min), and differs from the table.
# About the material's hue. The lit faces' specular highlight adds white, and a channel clipped at 1 turns
# the hue: an orange-shifted brick renders at up to 30 deg, the yellow marker at 51..60 deg.
BRICK_HUE_TOLERANCE_DEG = 32.0
MARKER_HUE_TOLERANCE_DEG = 18.0
MIN_CHROMA = 0.15  # grey, black and white parts (the arms, a white table) have none
MIN_VALUE = 0.15  # darker pixels have no reliable hue (the brick's unlit side faces are brighter)
# The summed channel differences from the table's colour: the table itself stays within 0.06 (its light
# falls off towards the corners), a brick even on a table tinted its own hue differs by 0.3 or more.
MIN_TABLE_CONTRAST = 0.2
# Sizes against the brick's top face as the camera sees it (its area in pixels is the same everywhere,
# the face being parallel to the image): the silhouette adds the side faces seen off the axis.
MIN_AREA, MAX_AREA = 0.7, 2.2
NOISE_AREA = 0.05  # smaller regions are specks, not a hidden brick
MARKER_AREA = (0.25, 3.0)  # the marker cap's top against a stud's
MARKER_SPLIT_ITERATIONS = 4  # of the 2-means split of the brick's hues: it settles in two or three
MAX_FIT_RMS_PX = 0.8  # a whole, unhidden brick's outline fits to about 0.3 px
MARKER_ANGLE_TOLERANCE_DEG = 30.0  # the marker's direction against the outline's nearest corner
MARKER_RADIUS_TOLERANCE = 0.4  # the marker's distance from the centre against the stud's, relative


class VisionError(DualarmError):
    """A frame the block's pose cannot be measured from: the block not seen, hidden, or ambiguous."""


class BlockNotFoundError(VisionError):
    """No brick-coloured region of the block's size in the frame."""


class AmbiguousBlockError(VisionError):
    """More than one region could be the block, or more than one marker."""


@dataclass(frozen=True)
class BlockColours:
    """RGB (0..1) of the brick and of its marker stud, as the material's colour (lighting aside)."""

    brick: tuple[float, float, float]
    marker: tuple[float, float, float]

    @classmethod
    def from_block_model(cls, path: Path | str = BLOCK_XML) -> BlockColours:
        """The colours of the simulated brick: assets/duplo/duplo.xml's `brick` and `marker` classes."""
        root = ET.parse(path).getroot()
        # Both classes hold a geom with an rgba in the shipped file; a broken one fails here, loudly enough.
        rgba = {
            d.get("class"): d.find("geom").get("rgba")  # type: ignore[union-attr]
            for d in root.iter("default")
            if d.get("class") in ("brick", "marker")
        }
        brick, marker = (
            tuple(float(v) for v in rgba[k].split()[:3])  # type: ignore[union-attr]
            for k in ("brick", "marker")
        )
        return cls(brick=brick, marker=marker)  # type: ignore[arg-type]  # three values each: rgb


@dataclass(frozen=True)
class Detection:
    """The block measured in one frame."""

    xy: np.ndarray  # (2,) m: the bottom face's centre on the table plane
    yaw: float  # rad, wrapped
    centre_px: np.ndarray  # (2,) the top face's centre in the image
    marker_px: np.ndarray  # (2,) the marker's centroid in the image
    area_px: int  # the silhouette's area
    fit_rms_px: float  # the outline's distance from the fitted silhouette, RMS
    # (k, 2) the fitted silhouette in the frame, for a person to check it on the frame; None for a mean of frames
    outline_px: np.ndarray | None = None

    def as_dict(self) -> dict:
        return {
            "x_mm": round(1e3 * float(self.xy[0]), 3),
            "y_mm": round(1e3 * float(self.xy[1]), 3),
            "yaw_deg": round(math.degrees(self.yaw), 3),
            "area_px": int(self.area_px),
            "fit_rms_px": round(float(self.fit_rms_px), 3),
        }


def mean_detection(seen: list[Detection]) -> Detection:
    """One pose from several frames of a block at rest: the camera's noise on each frame averages out.

    The yaw is the circular mean (frames either side of +-180 deg average to 180, not 0); the pixel
    figures are the frames' means, the area their median."""
    if not seen:
        raise ValueError("no detections to average")
    return Detection(
        xy=np.mean([d.xy for d in seen], axis=0),
        yaw=circular_mean([d.yaw for d in seen]),
        centre_px=np.mean([d.centre_px for d in seen], axis=0),
        marker_px=np.mean([d.marker_px for d in seen], axis=0),
        area_px=int(np.median([d.area_px for d in seen])),
        fit_rms_px=float(np.mean([d.fit_rms_px for d in seen])),
    )


def circular_mean(angles: ArrayLike) -> float:
    """The mean direction of angles (rad): either side of +-180 deg they average to 180, not 0."""
    a = np.asarray(angles, float)
    return float(np.arctan2(np.sin(a).mean(), np.cos(a).mean()))


def _hue_deg(rgb: tuple[float, float, float]) -> float:
    r, g, b = rgb
    hi, lo = max(rgb), min(rgb)
    if hi == lo:
        raise ValueError(f"colour {rgb} is grey: it has no hue to segment by")
    if hi == r:
        h = (g - b) / (hi - lo)
    elif hi == g:
        h = 2.0 + (b - r) / (hi - lo)
    else:
        h = 4.0 + (r - g) / (hi - lo)
    return (60.0 * h) % 360.0


def _channel_medians(frame: np.ndarray) -> np.ndarray:
    """np.median of each channel of a uint8 image, from its histogram (a tenth of the sort's time)."""
    n = frame.shape[0] * frame.shape[1]
    medians = np.empty(frame.shape[2])
    for c in range(frame.shape[2]):
        below = np.cumsum(np.bincount(frame[..., c].ravel(), minlength=256))
        # the values at sorted positions (n - 1) // 2 and n // 2, averaged as np.median averages them
        lo, hi = np.searchsorted(below, [(n - 1) // 2 + 1, n // 2 + 1])
        medians[c] = (float(lo) + float(hi)) / 2.0
    return medians


class BlockDetector:
    """detect(frame) -> Detection, for the cell's camera and block."""

    def __init__(
        self,
        camera: CameraModel,
        config: CellConfig,
        colours: BlockColours | None = None,
        max_fit_rms_px: float = MAX_FIT_RMS_PX,
    ):
        self.max_fit_rms_px = max_fit_rms_px
        self.camera = camera
        self.colours = colours if colours is not None else BlockColours.from_block_model()
        self.size = np.asarray(config.block.size, dtype=float)
        sx, sy, sz = self.size
        self._corners = np.array([[x, y, z] for z in (0.0, sz) for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2)])
        self._lens = lens(camera)  # the camera's numbers as the compiled outline fit takes them
        # The marker is the +x +y stud, on the DUPLO pitch (half the brick): 45 deg off the block's x axis.
        self._marker_radius = float(np.hypot(sx / 4, sy / 4))
        self._marker_z = sz + STUD_HEIGHT
        scale = camera.focal / (camera.position[2] - sz)
        self._top_area = sx * sy * scale * scale  # px, the top face seen from above, wherever it is
        self._marker_area = math.pi * (0.5 * STUD_DIAMETER * camera.focal / (camera.position[2] - self._marker_z)) ** 2
        self._brick_hue, self._marker_hue = (_hue_deg(c) for c in (self.colours.brick, self.colours.marker))

    # -- segmentation ------------------------------------------------------------------------------

    def masks(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(brick, marker) pixel masks of an RGB frame; the marker's holds anything of its colour, the table too."""
        return self._masks(*self._pixels(frame))

    def _masks(self, hue: np.ndarray, coloured: np.ndarray, contrast: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        degrees = np.arange(256) * (360.0 / 256.0)

        def near(target: float, tolerance: float) -> np.ndarray:
            return coloured & (np.abs((degrees - target + 180.0) % 360.0 - 180.0) <= tolerance)[hue]

        # The marker is looked for on the brick only, where the table's colour does not matter.
        return (
            near(self._brick_hue, BRICK_HUE_TOLERANCE_DEG) & contrast,
            near(self._marker_hue, MARKER_HUE_TOLERANCE_DEG),
        )

    def _pixels(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(hue 0..255 for 0..360 deg, has a colour, differs from the table) per pixel of an RGB frame."""
        import cv2

        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise VisionError(f"a frame must be an RGB uint8 image, got shape {frame.shape} of {frame.dtype}")
        if frame.shape[:2] != (self.camera.height, self.camera.width):
            raise VisionError(
                f"the frame is {frame.shape[1]} x {frame.shape[0]}, the camera model "
                f"{self.camera.width} x {self.camera.height} (cell.toml [camera])"
            )
        r, g, b = frame[..., 0], frame[..., 1], frame[..., 2]
        hi, lo = cv2.max(cv2.max(r, g), b), cv2.min(cv2.min(r, g), b)
        # The table fills most of the view: whatever its colour and light, the median pixel is table.
        table = _channel_medians(frame[::4, ::4])
        contrast = sum(cv2.absdiff(frame[..., i], float(table[i])).astype(np.int16) for i in range(3))
        coloured = (cv2.subtract(hi, lo) >= 255 * MIN_CHROMA) & (hi >= 255 * MIN_VALUE)
        return cv2.cvtColor(frame, cv2.COLOR_RGB2HSV_FULL)[..., 0], coloured, contrast >= 255 * MIN_TABLE_CONTRAST

    def detect(self, frame: np.ndarray) -> Detection:
        """The block's pose in `frame`; VisionError when it is not there, hidden, cut or ambiguous."""
        import cv2

        hue, coloured, contrast = self._pixels(frame)
        region = self._block_region(hue, coloured, contrast)
        contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        contour = max(contours, key=len)[:, 0, :].astype(float) + 0.5  # pixel centres
        filled = np.zeros_like(region)
        cv2.drawContours(filled, [max(contours, key=len)], -1, 1, thickness=cv2.FILLED)
        area = int(filled.sum())

        xy, yaw90, rms = self._fit_outline(contour, filled)
        if rms > self.max_fit_rms_px:
            raise VisionError(
                f"the outline does not fit a 2x2 brick (RMS {rms:.2f} px, at most "
                f"{self.max_fit_rms_px:g}): "
                f"partly hidden, tilted, or another object touching it?"
            )
        marker_px = self._marker(hue, coloured, filled)
        yaw = self._quarter(xy, yaw90, marker_px)
        centre_px = self.camera.project(np.array([xy[0], xy[1], self.size[2]]))
        return Detection(
            xy=xy,
            yaw=yaw,
            centre_px=centre_px,
            marker_px=marker_px,
            area_px=area,
            fit_rms_px=rms,
            outline_px=self.silhouette(xy[0], xy[1], yaw),
        )

    def _block_region(self, hue: np.ndarray, coloured: np.ndarray, contrast: np.ndarray) -> np.ndarray:
        """The block's one region (uint8 mask): the brick's colour of a 2x2 brick's size, whole in the view."""
        import cv2

        brick, marker = self._masks(hue, coloured, contrast)
        # A bright light turns the lit faces towards the marker's hue: the region is the brick's colour and the
        # marker's, off the table.
        brick = brick | (marker & contrast)
        # The marker cuts a hole in the brick's region, which closing and filling its outline mend.
        region = cv2.morphologyEx(brick.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        n, labels, stats, _ = cv2.connectedComponentsWithStats(region, connectivity=8)
        label = self._block_label(n, stats)
        x0, y0, w, h = stats[label, :4]
        if x0 == 0 or y0 == 0 or x0 + w >= self.camera.width or y0 + h >= self.camera.height:
            raise BlockNotFoundError("the block lies at the edge of the camera's view (its outline is cut)")
        return (labels == label).astype(np.uint8)

    def _block_label(self, n: int, stats: np.ndarray) -> int:
        """Which of the `n` labelled regions (`stats`: OpenCV's, label 0 the background) is the block: the one
        of a 2x2 brick's size; none, or more than one, is an error that says what was seen."""
        import cv2

        areas = stats[1:, cv2.CC_STAT_AREA]
        order = np.argsort(-areas)
        candidates = [1 + i for i in order if areas[i] >= MIN_AREA * self._top_area]
        big = [1 + i for i in order if areas[i] > MAX_AREA * self._top_area]
        if big and not candidates[len(big) :]:
            raise AmbiguousBlockError(
                f"a brick-coloured region of {areas[big[0] - 1]} px, more than a 2x2 brick "
                f"(about {self._top_area:.0f} px): bricks touching, or something else red?"
            )
        candidates = [c for c in candidates if c not in big]
        if not candidates:
            largest = int(areas[order[0]]) if n > 1 else 0
            if largest >= NOISE_AREA * self._top_area:
                raise BlockNotFoundError(
                    f"the block is not whole in the frame: the largest brick-coloured region "
                    f"is {largest} px of the {self._top_area:.0f} px a 2x2 brick covers "
                    f"(hidden by an arm, or partly outside the view?)"
                )
            raise BlockNotFoundError(
                "no block in the frame: nothing of the brick's colour (is it off the table, "
                "outside the view, or under an arm?)"
            )
        if len(candidates) > 1:
            where = ", ".join(
                f"({stats[c, 0] + stats[c, 2] / 2:.0f}, {stats[c, 1] + stats[c, 3] / 2:.0f})" for c in candidates
            )
            raise AmbiguousBlockError(
                f"{len(candidates)} regions look like the block, at pixels {where}: take the other bricks off the table"
            )
        return int(candidates[0])

    # -- geometry ------------------------------------------------------------------------------------

    def silhouette(self, x: float, y: float, yaw: float) -> np.ndarray:
        """The outline (k, 2) the camera sees of a brick at (x, y, yaw): a convex polygon, counter-clockwise
        on the screen (rows downwards)."""
        import cv2

        c, s = math.cos(yaw), math.sin(yaw)
        world = self._corners @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) + np.array([x, y, 0.0])
        hull = cv2.convexHull(self.camera.project(world).astype(np.float32))[:, 0, :].astype(float)
        return hull

    def _fit_outline(self, contour: np.ndarray, filled: np.ndarray) -> tuple[np.ndarray, float, float]:
        import cv2

        (cu, cv), _, angle = cv2.minAreaRect(contour.astype(np.float32))
        # The silhouette's centre lies between the top and bottom faces' projections.
        xy0 = self.camera.to_plane(np.array([cu, cv]), 0.5 * self.size[2])
        yaw0 = -math.radians(angle)  # rows go down: an image angle is the negative of a world one
        fit = least_squares(
            outline_distance,
            np.array([xy0[0], xy0[1], yaw0]),
            args=(contour, self._corners, self._lens),
            loss="soft_l1",
            f_scale=0.5,
            x_scale=np.array([1e-3, 1e-3, 1e-2]),
            diff_step=np.array([1e-4, 1e-4, 1e-3]) / np.maximum(1.0, np.abs([xy0[0], xy0[1], yaw0])),
        )
        residual = outline_distance(fit.x, contour, self._corners, self._lens)
        return fit.x[:2].copy(), float(fit.x[2]), float(np.sqrt(np.mean(residual**2)))

    def _marker(self, hue: np.ndarray, coloured: np.ndarray, filled: np.ndarray) -> np.ndarray:
        """The marker stud's centroid: the brick's pixels split in two by hue (2-means, from the region's median
        hue, the brick's as it fills most of it, and the marker's model colour), the stud the one region of the
        marker's side of a stud's size. Light and white balance move both hues, the brick's towards the
        marker's in a bright light; the split follows them."""
        import cv2

        on_brick = coloured & filled.astype(bool)
        degrees = hue[on_brick] * (360.0 / 256.0)
        about_brick = (degrees - self._brick_hue + 180.0) % 360.0 - 180.0  # unwrapped about the model's hue
        centres = np.array([self._brick_hue + float(np.median(about_brick)), self._marker_hue])
        for _ in range(MARKER_SPLIT_ITERATIONS):
            distance = np.abs((degrees[:, None] - centres[None, :] + 180.0) % 360.0 - 180.0)
            is_marker = distance[:, 1] < distance[:, 0]
            for k, members in enumerate((~is_marker, is_marker)):
                if members.any():
                    centres[k] = math.degrees(circular_mean(np.radians(degrees[members])))
        inside = np.zeros(hue.shape, np.uint8)
        inside[on_brick] = is_marker
        n, _, stats, centroids = cv2.connectedComponentsWithStats(inside, connectivity=8)
        lo, hi = (f * self._marker_area for f in MARKER_AREA)
        found = [i for i in range(1, n) if lo <= stats[i, cv2.CC_STAT_AREA] <= hi]
        if not found:
            seen = int(stats[1:, cv2.CC_STAT_AREA].max()) if n > 1 else 0
            raise VisionError(
                f"the block's marker stud is not seen ({seen} px of its colour on the block, "
                f"a stud is about {self._marker_area:.0f} px): its yaw cannot be told"
            )
        if len(found) > 1:
            raise AmbiguousBlockError(f"{len(found)} marker-coloured spots on the block: its yaw cannot be told")
        return centroids[found[0]] + 0.5

    def _quarter(self, xy: np.ndarray, yaw90: float, marker_px: np.ndarray) -> float:
        """The yaw whose +x +y corner the marker is at, from the outline's yaw modulo 90 deg."""
        rel = self.camera.to_plane(marker_px, self._marker_z) - xy
        radius = float(np.hypot(*rel))
        if abs(radius - self._marker_radius) > MARKER_RADIUS_TOLERANCE * self._marker_radius:
            raise VisionError(
                f"the marker is {1e3 * radius:.1f} mm from the block's centre, a corner stud "
                f"{1e3 * self._marker_radius:.1f} mm: not the block's marker?"
            )
        seen = math.atan2(rel[1], rel[0]) - math.pi / 4
        quarter = round(float(wrap(seen - yaw90)) / (math.pi / 2))
        yaw = float(wrap(yaw90 + quarter * math.pi / 2))
        off = abs(float(wrap(seen - yaw)))
        if off > math.radians(MARKER_ANGLE_TOLERANCE_DEG):
            raise VisionError(
                f"the marker lies {math.degrees(off):.0f} deg off the outline's nearest corner: "
                f"the block's yaw cannot be told"
            )
        return yaw
