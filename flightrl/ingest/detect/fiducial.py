"""Fiducial-marked pads: ArUco and AprilTag markers of OpenCV's dictionaries (``cv2.aruco``).

The pad detector's coarse search hands over the dark quadrilaterals it met (a marker's black
border and the black cells joined to it form one); each is cut out at full resolution with a
margin, looked at cheaply first (light cells inside, a light margin outside, and, rectified, a
dark band inside each of its four sides: a marker's black border), enlarged to about
``DECODE_PX`` pixels when small, and decoded there with
``cv2.aruco.ArucoDetector.detectMarkersMultiDict`` against ``DICTIONARIES``. Decoding a few
windows costs far less than running the marker detector over whole frames, and a decoded code
is a near-certain pad: random texture does not carry a valid codeword of these families.
"""

from __future__ import annotations

import threading

import cv2
import numpy as np

from flightrl.ingest.detect.pad_styles import FIDUCIAL_DICTIONARIES

DICTIONARIES = FIDUCIAL_DICTIONARIES
"""4×4, 5×5 and 6×6 ArUco and AprilTag 36h11: the common families on printed landing pads."""
DECODE_PX = 64
"""Markers smaller than this (pixels across) are enlarged to it before decoding."""
MAX_WINDOWS = 24
"""Most candidate windows decoded per frame (largest first)."""

_local = threading.local()


def _detector() -> tuple[cv2.aruco.ArucoDetector, list[int]]:
    """One detector per thread (OpenCV's detector objects are not thread-safe), and each
    dictionary's marker side in cells (code and black border)."""
    if not hasattr(_local, "detector"):
        dictionaries = [cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)) for name in DICTIONARIES]
        params = cv2.aruco.DetectorParameters()
        params.minMarkerPerimeterRate = 0.2
        params.maxMarkerPerimeterRate = 4.0
        params.adaptiveThreshWinSizeMin, params.adaptiveThreshWinSizeMax = 7, 27
        params.adaptiveThreshWinSizeStep = 10
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.errorCorrectionRate = 0.6
        detector = cv2.aruco.ArucoDetector(dictionaries[0], params)
        detector.setDictionaries(dictionaries)
        _local.detector = detector
        _local.cells = [d.markerSize + 2 for d in dictionaries]
    return _local.detector, _local.cells


def _marker_like(gray: np.ndarray, quad: np.ndarray) -> bool:
    """A cheap look before decoding: a marker is a dark square with light cells inside it and a
    light margin around it."""
    x, y, w, h = cv2.boundingRect(np.round(quad).astype(np.int32))
    g = max(2, max(w, h) // 6)
    x0, y0 = max(x - g, 0), max(y - g, 0)
    window = gray[y0 : y + h + g, x0 : x + w + g]
    inside = np.zeros(window.shape, np.uint8)
    cv2.fillPoly(inside, [np.round(quad.reshape(-1, 2) - [x0, y0]).astype(np.int32)], 1)
    margin = cv2.dilate(inside, np.ones((2 * g + 1, 2 * g + 1), np.uint8)) - inside
    core = cv2.erode(inside, np.ones((3, 3), np.uint8))
    core_px = cv2.countNonZero(core)
    if not cv2.countNonZero(margin) or not core_px:
        return False
    light = cv2.mean(window, margin)[0]
    dark = cv2.minMaxLoc(window, core)[0]
    if light - dark < 40:
        return False
    cells = cv2.countNonZero(((window > (light + dark) / 2) & (core > 0)).astype(np.uint8)) / core_px
    return 0.1 < cells < 0.8 and _dark_border(window, quad - [x0, y0], (light + dark) / 2)


RECTIFIED_PX = 32
"""The side a candidate is rectified to for the border test (a marker's border cell: 4–5 pixels)."""
MIN_BORDER_DARK = 0.4
"""Least dark fraction of each side's border band: a marker's black border is dark all round (on
the labelled set 95% of the decoded windows had ≥ 0.41, blur and corner error take the rest); a
dark H's hull (its notches open on two sides) and most texture are not (83% of the windows
that did not decode were below 0.4)."""


def _dark_border(window: np.ndarray, quad: np.ndarray, threshold: float) -> bool:
    """Whether the quadrilateral, rectified, has a dark band just inside each of its four sides."""
    hull = cv2.convexHull(quad.reshape(-1, 1, 2).astype(np.float32))
    corners = cv2.approxPolyDP(hull, 0.08 * cv2.arcLength(hull, True), True).reshape(-1, 2)
    if len(corners) != 4:
        return True  # no four clear corners: the decoder decides
    n = RECTIFIED_PX
    square = np.float32([[0, 0], [n, 0], [n, n], [0, n]]) - 0.5
    if cv2.contourArea(corners, oriented=True) * cv2.contourArea(square, oriented=True) < 0:
        square = square[::-1].copy()  # the same turning direction as the hull's corners
    warp = cv2.getPerspectiveTransform(corners.astype(np.float32), square)
    rectified = cv2.warpPerspective(window, warp, (n, n), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    dark = rectified < threshold
    # The outer 3 pixels of each side (the border cell is 4–5), clear of the corners.
    sides = (dark[:3, 4:-4], dark[-3:, 4:-4], dark[4:-4, :3], dark[4:-4, -3:])
    return min(float(side.mean()) for side in sides) >= MIN_BORDER_DARK


def fiducial_marks(image: np.ndarray, quads: list[np.ndarray]):
    """Marks (``pad.Mark``, kind ``fiducial``) of the markers decoded in the windows of ``quads``
    ((K, 1, 2) full-resolution outlines) of ``image`` (RGB or grey). ``axis[0]`` of each mark holds the
    marker's side in cells."""
    from flightrl.ingest.detect.pad import Mark

    detector, cells = _detector()
    marks: list[Mark] = []
    tried: list[tuple[float, float, float]] = []
    for quad in sorted(quads, key=cv2.contourArea, reverse=True)[:MAX_WINDOWS]:
        x, y, w, h = cv2.boundingRect(np.round(quad).astype(np.int32))
        cx, cy, side = x + w / 2, y + h / 2, max(w, h)
        if any(abs(cx - tx) < 0.2 * ts and abs(cy - ty) < 0.2 * ts and 0.7 < side / ts < 1.4 for tx, ty, ts in tried):
            continue  # the same quadrilateral, found again at the other level
        tried.append((cx, cy, side))
        if any(cv2.pointPolygonTest(m.contour, (cx, cy), False) >= 0 for m in marks):
            continue  # a window inside a marker already decoded
        # a window three markers wide: the quadrilateral is often the marker's dark part alone, and the decoder needs
        # the whole marker and its light quiet zone (a third of a side each way decoded 82% of the labelled set's
        # fiducial pads of ≥ 30 px, seed 0; a whole side, 88%)
        margin = side + 4
        x0, y0 = max(x - margin, 0), max(y - margin, 0)
        window = image[y0 : y + h + margin, x0 : x + w + margin]
        window = cv2.cvtColor(window, cv2.COLOR_RGB2GRAY) if window.ndim == 3 else window
        if not _marker_like(window, quad - np.float32([x0, y0])):
            continue
        scale = max(1.0, DECODE_PX / max(side, 1))
        if scale > 1:
            window = cv2.resize(window, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
        corners, ids, _, which = detector.detectMarkersMultiDict(window)
        for corner, index in zip(corners, np.asarray(which).reshape(-1), strict=False):
            points = (corner.reshape(-1, 1, 2) + 0.5) / scale - 0.5 + np.float32([x0, y0])
            marks.append(Mark("fiducial", points.astype(np.float32), 1.0, (float(cells[int(index)]), 0.0)))
    return marks
