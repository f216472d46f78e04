"""AprilTag detection with pupil-apriltags, worked around its binding's defects.

Defects of pupil-apriltags 1.0.4's Python binding and what this module does about them:

- ``decode_sharpening`` is cast to an int (the C default 0.25 becomes 0): the value is written
  into the C detector struct after construction.
- Only one of several space-separated families is registered: one detector per family.
- A detector's destructor can crash (it frees the tag family before the C detector, whose
  destructor then reads the freed family): detectors are created once per thread, family and
  settings and kept for the thread's life (:class:`threading.local`), and are destroyed in the
  right order by :class:`_OwnedDetector`.

Corner convention: :attr:`TagDetection.corners_px` is the detector's own convention (the centre of
the top-left pixel is (0.5, 0.5), as the AprilTag C library prints it), in the detector's corner
order (for a tag printed upright: bottom-left, bottom-right, top-right, top-left, i.e.
(-h, -h), (+h, -h), (+h, +h), (-h, +h) in the tag frame). Pose estimation needs OpenCV's
convention (top-left pixel centre at (0, 0)): :attr:`TagDetection.corners_opencv_px`, and
:func:`undistort_corners` removes lens distortion.

Corner refinement (:func:`refine_corners`) aligns each tag's known bit pattern to the image with
OpenCV's ECC (a homography, in the undistorted image), using every edge inside the tag instead
of the four outer ones: on the simulated rig with image noise this cuts the pose's scatter about
tenfold, which is what the 0.05 mm / 0.005 degree repeatability needs.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from voke.board import tag_black_cells, tag_image
from voke.config import check_config, within
from voke.geometry import Intrinsics

#: Families the pupil-apriltags library can decode.
FAMILIES = (
    "tag16h5",
    "tag25h9",
    "tag36h11",
    "tagCircle21h7",
    "tagCircle49h12",
    "tagCustom48h12",
    "tagStandard41h12",
    "tagStandard52h13",
)

#: Offset from the detector's pixel convention to OpenCV's, pixels.
APRILTAG_TO_OPENCV_PX = -0.5

#: Finest template used by corner refinement, pixels per tag cell.
MAX_TEMPLATE_CELL_PX = 32

#: Smallest image side the detector is given, pixels. The smallest tag of any family (tag16h5
#: with its white border) is 8 cells across, one pixel per cell at the least; and the C library
#: crashes the process (segmentation fault) on images under 3 pixels tall.
MIN_IMAGE_SIDE_PX = 8


@dataclass(frozen=True)
class DetectorSettings:
    """AprilTag detector parameters (the defaults reproduce the C library's own test).

    Attributes:
        quad_decimate: detect quads on an image decimated by this factor (1 = full resolution;
            2 is about 5x faster with slightly worse corners).
        quad_sigma: Gaussian blur sigma applied before quad detection, pixels (0 = none).
        refine_edges: snap quad edges to strong gradients.
        decode_sharpening: sharpening of the decoded bit image (the C library's default 0.25).
        nthreads: threads the C detector uses.
    """

    quad_decimate: float = field(default=1.0, metadata=within(1, 64))
    quad_sigma: float = field(default=0.0, metadata=within(0, 100))
    refine_edges: bool = False
    decode_sharpening: float = field(default=0.25, metadata=within(0, 100))
    nthreads: int = field(default=1, metadata=within(1, 256))

    def __post_init__(self) -> None:
        check_config(self, "detector")


@dataclass(frozen=True)
class TagDetection:
    """One detected tag.

    Attributes:
        family: tag family (``tag36h11``).
        tag_id: decoded id.
        corners_px: (4, 2) corners x, y in the detector's convention and order (see the module
            docstring), pixels.
        center_px: (2,) tag centre, detector convention, pixels.
        decision_margin: how clearly the bits were decoded (higher is better; below about 30 the
            decoding is doubtful).
        hamming: number of corrected bit errors.
        refined: the corners were refined by :func:`refine_corners` (not the detector's own).
    """

    family: str
    tag_id: int
    corners_px: np.ndarray
    center_px: np.ndarray
    decision_margin: float
    hamming: int
    refined: bool = False

    @property
    def corners_opencv_px(self) -> np.ndarray:
        """(4, 2) corners in OpenCV's pixel convention (top-left pixel centre at (0, 0))."""
        return self.corners_px + APRILTAG_TO_OPENCV_PX


class _OwnedDetector:
    """A pupil-apriltags detector that is destroyed in the right order.

    The binding's ``__del__`` destroys the tag family before the C detector, whose destructor
    then reads the freed family (``apriltag_detector_clear_families``): a use-after-free that
    crashes now and then. This holder destroys the detector first, then the family, and leaves
    the binding's ``__del__`` nothing to do.
    """

    def __init__(self, family: str, settings: DetectorSettings) -> None:
        from pupil_apriltags import Detector

        self.detector = Detector(
            families=family,
            nthreads=settings.nthreads,
            quad_decimate=settings.quad_decimate,
            quad_sigma=settings.quad_sigma,
            refine_edges=int(settings.refine_edges),
            decode_sharpening=settings.decode_sharpening,
        )
        # The binding truncates decode_sharpening to an int; write the real value.
        self.detector.tag_detector_ptr.contents.decode_sharpening = float(
            settings.decode_sharpening
        )

    def __del__(self) -> None:
        det = getattr(self, "detector", None)
        if det is None or det.tag_detector_ptr is None:
            return
        libc = det.libc
        libc.apriltag_detector_destroy.restype = None
        libc.apriltag_detector_destroy(det.tag_detector_ptr)
        for name, family in det.tag_families.items():
            destroy = getattr(libc, f"{name}_destroy")
            destroy.restype = None
            destroy(family)
        det.tag_detector_ptr = None
        det.tag_families = {}


_local = threading.local()


def _detector(family: str, settings: DetectorSettings):
    """The calling thread's long-lived detector for ``family`` and ``settings``."""
    if family not in FAMILIES:
        raise ValueError(f"unknown tag family {family!r}; expected one of {list(FAMILIES)}")
    cache = getattr(_local, "detectors", None)
    if cache is None:
        cache = _local.detectors = {}
    key = (family, settings)
    if key not in cache:
        cache[key] = _OwnedDetector(family, settings)
    return cache[key].detector


def to_gray(image: np.ndarray, order: str = "rgb") -> np.ndarray:
    """An 8-bit grey image (H, W) from a grey (H, W), (H, W, 1) or colour (H, W, 3) image.

    Args:
        image: uint8 image.
        order: channel order of a colour image, ``rgb`` (VOKE's frames) or ``bgr`` (OpenCV's).
    """
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"expected an 8-bit image, got dtype {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim == 2:
        return np.ascontiguousarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        code = cv2.COLOR_RGB2GRAY if order == "rgb" else cv2.COLOR_BGR2GRAY
        return cv2.cvtColor(image, code)
    raise ValueError(f"expected an (H, W) or (H, W, 3) image, got shape {image.shape}")


def check_detectable(gray: np.ndarray, what: str = "image", decimate: float = 1.0) -> None:
    """Raise ValueError (naming ``what``) when a grey image (H, W) is too small to hold a tag.

    Such an image never reaches the AprilTag library (see :data:`MIN_IMAGE_SIDE_PX`), and
    neither does one that ``decimate`` (the detector's ``quad_decimate``) shrinks below that
    (the library crashed the process on ``--decimate 300``).
    """
    height, width = gray.shape
    if min(height, width) < MIN_IMAGE_SIDE_PX:
        raise ValueError(
            f"{what}: the image is {width}x{height} pixels, too small to hold an AprilTag "
            f"(at least {MIN_IMAGE_SIDE_PX}x{MIN_IMAGE_SIDE_PX})"
        )
    if min(height, width) / decimate < MIN_IMAGE_SIDE_PX:
        raise ValueError(
            f"{what}: decimating the {width}x{height} image by {decimate:g} leaves fewer than "
            f"{MIN_IMAGE_SIDE_PX} pixels a side; use a smaller --decimate"
        )


def detect_tags(
    image: np.ndarray,
    family: str = "tag36h11",
    *,
    settings: DetectorSettings | None = None,
    order: str = "rgb",
    what: str = "image",
) -> list[TagDetection]:
    """Detect the AprilTags of one family in an image.

    Args:
        image: uint8 grey (H, W) or colour (H, W, 3) image.
        family: tag family.
        settings: detector parameters (default :class:`DetectorSettings`).
        order: channel order of a colour image (``rgb`` or ``bgr``).
        what: names the image in error messages (a file, a camera).

    Returns:
        The detections sorted by id, then by the corners' position (as the C library's test
        prints them).

    Raises:
        ValueError: the image is too small to hold a tag (:func:`check_detectable`).
    """
    gray = to_gray(image, order)
    settings = settings or DetectorSettings()
    check_detectable(gray, what, settings.quad_decimate)
    detector = _detector(family, settings)
    found = [
        TagDetection(
            family=family,
            tag_id=int(d.tag_id),
            corners_px=np.asarray(d.corners, dtype=float).reshape(4, 2),
            center_px=np.asarray(d.center, dtype=float).reshape(2),
            decision_margin=float(d.decision_margin),
            hamming=int(d.hamming),
        )
        for d in detector.detect(gray)
    ]
    return sorted(found, key=lambda d: (d.tag_id, *d.corners_px.ravel().tolist()))


def read_image_gray(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as 8-bit grey (H, W).

    Raises:
        FileNotFoundError: the file is missing or is not an image OpenCV can decode.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: image not found")
    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if gray is None:
        raise FileNotFoundError(f"{path}: not an image OpenCV can read")
    return gray


def read_image_rgb(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as (H, W, 3) uint8 RGB.

    Raises:
        FileNotFoundError: the file is missing or is not an image OpenCV can decode.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: image not found")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(f"{path}: not an image OpenCV can read")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


#: Iterations of OpenCV's iterative undistortion (its default of 5 leaves tenths of a pixel near
#: the corners of strongly distorted images).
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-10)


def undistort_corners(
    corners_opencv_px: np.ndarray, intr: Intrinsics, normalised: bool = False
) -> np.ndarray:
    """Remove lens distortion from corners (N, 2) in OpenCV's pixel convention.

    Args:
        corners_opencv_px: (N, 2) distorted pixels.
        intr: the camera's intrinsics.
        normalised: return normalised image coordinates (x/z, y/z) instead of ideal pixels.

    Returns:
        (N, 2) ideal pixels (the same camera matrix, no distortion) or normalised coordinates.
    """
    pts = np.asarray(corners_opencv_px, dtype=np.float64).reshape(-1, 1, 2)
    P = None if normalised else intr.K
    out = cv2.undistortPoints(
        pts, intr.K, intr.dist_array, R=None, P=P, criteria=UNDISTORT_CRITERIA
    )
    return out.reshape(-1, 2)


@dataclass(frozen=True)
class RefineSettings:
    """Corner refinement by aligning each tag's known bit pattern to the image.

    Attributes:
        min_correlation: keep a refinement only when the aligned template and the image correlate
            at least this well (partly hidden or blurred tags fall back to the detector's corners).
        max_shift_px: keep a refinement only when no corner moved further than this from the
            detector's corner, pixels.
        blur_px: Gaussian filter size OpenCV's ECC applies to template and image (odd, pixels).
        max_iterations: ECC iterations.
    """

    min_correlation: float = 0.8
    max_shift_px: float = 1.5
    blur_px: int = 3
    max_iterations: int = 100


def _template_corners(cells: int, pixels_per_cell: int) -> np.ndarray:
    """The black square's corners (4, 2) in a tag template with one white border cell.

    In detector order, OpenCV pixel convention (template pixel centres at integers).
    """
    lo = pixels_per_cell - 0.5
    hi = (cells + 1) * pixels_per_cell - 0.5
    return np.array([[lo, hi], [hi, hi], [hi, lo], [lo, lo]], dtype=np.float32)


def _refine_one(
    image: np.ndarray, corners: np.ndarray, family: str, tag_id: int, settings: RefineSettings
) -> np.ndarray | None:
    """ECC-aligned corners (4, 2) of one tag in an undistorted float32 image, or None."""
    cells = tag_black_cells(family)
    edge_px = float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))
    # ECC samples the image at the template's pixels: a template coarser than the image aliases
    # the tag's hard edges and biases the fit by up to half a pixel, so it is at least as fine
    # (and the image is smoothed for tags larger than the finest template).
    cell_px = edge_px / cells
    ppc = int(np.clip(np.ceil(cell_px), 4, MAX_TEMPLATE_CELL_PX))
    template = tag_image(family, tag_id, ppc).astype(np.float32)
    src = _template_corners(cells, ppc)
    margin = 0.3 * edge_px + 8
    x0 = int(max(np.floor(corners[:, 0].min() - margin), 0))
    y0 = int(max(np.floor(corners[:, 1].min() - margin), 0))
    x1 = int(min(np.ceil(corners[:, 0].max() + margin), image.shape[1]))
    y1 = int(min(np.ceil(corners[:, 1].max() + margin), image.shape[0]))
    roi = np.ascontiguousarray(image[y0:y1, x0:x1])
    if cell_px > ppc:
        roi = cv2.GaussianBlur(roi, (0, 0), 0.5 * cell_px / ppc)
    start = cv2.getPerspectiveTransform(src, (corners - [x0, y0]).astype(np.float32))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, settings.max_iterations, 1e-7)
    try:
        correlation, warp = cv2.findTransformECC(
            template,
            roi,
            start.astype(np.float32),
            cv2.MOTION_HOMOGRAPHY,
            criteria,
            None,
            settings.blur_px,
        )
    except cv2.error:
        return None
    if correlation < settings.min_correlation:
        return None
    refined = cv2.perspectiveTransform(src.reshape(-1, 1, 2), warp).reshape(4, 2) + [x0, y0]
    if np.max(np.linalg.norm(refined - corners, axis=1)) > settings.max_shift_px:
        return None
    return refined


def refine_corners(
    image: np.ndarray,
    detections: list[TagDetection],
    intr: Intrinsics | None = None,
    *,
    settings: RefineSettings | None = None,
    order: str = "rgb",
) -> list[TagDetection]:
    """Refine detected corners by aligning each tag's bit pattern to the image.

    The detector fits each tag's outer edges only; OpenCV's ECC alignment
    (:func:`cv2.findTransformECC`, a homography) also uses every edge between the tag's bits,
    which makes the corners several times more repeatable under image noise. With lens
    distortion the image is undistorted first (a homography maps a planar tag only in an ideal
    pinhole image) and the refined corners are distorted back. Tags whose alignment fails or
    disagrees with the detector keep the detector's corners (``refined`` stays False).

    Args:
        image: the image the detections came from, uint8 grey or colour.
        detections: detections of :func:`detect_tags`.
        intr: the camera's intrinsics, for undistortion (None: no distortion).
        settings: refinement thresholds.
        order: channel order of a colour image.

    Returns:
        The detections in the same order, corners in the detector's convention.
    """
    settings = settings or RefineSettings()
    gray = to_gray(image, order)
    distorted = intr is not None and bool(np.any(intr.dist_array))
    if distorted:
        gray = cv2.undistort(gray, intr.K, intr.dist_array)
    work = gray.astype(np.float32)
    out = []
    for det in detections:
        corners = det.corners_opencv_px
        if distorted:
            corners = undistort_corners(corners, intr)
        try:
            refined = _refine_one(work, corners, det.family, det.tag_id, settings)
        except ValueError:  # a family without a known bit pattern
            refined = None
        if refined is None:
            out.append(det)
            continue
        if distorted:
            rays = (np.column_stack([refined, np.ones(4)])) @ np.linalg.inv(intr.K).T
            refined, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), intr.K, intr.dist_array)
            refined = refined.reshape(4, 2)
        refined = refined - APRILTAG_TO_OPENCV_PX
        out.append(replace(det, corners_px=refined, center_px=quad_center(refined), refined=True))
    return out


def quad_center(corners: np.ndarray) -> np.ndarray:
    """Where the diagonals of a quadrilateral (4, 2) cross: the image of a square's centre."""
    h = np.column_stack([corners, np.ones(4)])
    x = np.cross(np.cross(h[0], h[2]), np.cross(h[1], h[3]))
    return x[:2] / x[2]


def detection_to_dict(det: TagDetection) -> dict:
    """A JSON-ready dict of a detection (detector corner convention)."""
    return {
        "family": det.family,
        "id": det.tag_id,
        "corners_px": np.round(det.corners_px, 4).tolist(),
        "center_px": np.round(det.center_px, 4).tolist(),
        "decision_margin": round(det.decision_margin, 3),
        "hamming": det.hamming,
    }


def format_detection(det: TagDetection) -> str:
    """One line per detection, in the layout of the AprilTag C library's test files.

    ``id, (x1 y1), (x2 y2), (x3 y3), (x4 y4)``, then margin and hamming distance.
    """
    corners = ", ".join(f"({x:.4f} {y:.4f})" for x, y in det.corners_px)
    return f"{det.tag_id}, {corners}, margin {det.decision_margin:.1f}, hamming {det.hamming}"
