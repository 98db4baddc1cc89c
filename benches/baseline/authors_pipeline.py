#!/usr/bin/env python3
"""The authors' per-frame localization, as their ROS node does it, timed on breadcrumb's frames.

Per frame: ArUco detection (OpenCV's AprilTag 36h11 dictionary, the family the frames carry),
cornerSubPix on the corners, cv2.fisheye.undistortPoints, solvePnP per marker (IPPE_SQUARE on
the undistorted, normalized corners), and their two-marker fusion (inverse-covariance weighting
of the two camera positions with a fixed covariance each). The frames are loaded first; only the
per-frame work is timed, as breadcrumb's loop is.

    python3 authors_pipeline.py FRAMES_DIR [--repeat N] [--rate-hz R]

prints {"frames":..,"p50_ms":..,"p99_ms":..,"mean_markers":..}. With --rate-hz the frames are
taken at that rate, as a node fed by the camera takes them (and as breadcrumb's loop is timed),
rather than back to back: between frames the process sleeps, as it would waiting for the next.
"""
import glob
import json
import os
import sys
import time

import cv2
import numpy as np

# The shipped camera (services/camera-model/cameras/flir_senko_tank.yaml): Kannala-Brandt.
K = np.array([[443.461445, -0.768603, 729.970964],
              [0.0, 442.918447, 536.589714],
              [0.0, 0.0, 1.0]])
D = np.array([0.019230488157817856, -0.005150626645486822,
              0.006663809618276714, -0.0016422394287517912])
SIDE = 0.1143
H = SIDE / 2.0
OBJECT = np.array([[-H, H, 0.0], [H, H, 0.0], [H, -H, 0.0], [-H, -H, 0.0]])
SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)


def make_detector():
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
    return cv2.aruco.ArucoDetector(dictionary, params)


def localize(detector, gray):
    corners, ids, _ = detector.detectMarkers(gray)
    if ids is None:
        return 0, None
    positions = []
    for c in corners:
        pts = c.reshape(-1, 1, 2).astype(np.float32)
        cv2.cornerSubPix(gray, pts, (5, 5), (-1, -1), SUBPIX)
        und = cv2.fisheye.undistortPoints(pts.astype(np.float64), K, D)
        ok, _rvec, tvec = cv2.solvePnP(OBJECT, und.reshape(-1, 2), np.eye(3), None,
                                       flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if ok:
            positions.append(tvec.reshape(3))
    if len(positions) >= 2:
        # Their two-marker fusion: inverse-covariance weighting, one fixed covariance each.
        s1 = s2 = np.diag([1e-5, 1e-5, 4e-5])
        i1, i2 = np.linalg.inv(s1), np.linalg.inv(s2)
        fused = np.linalg.inv(i1 + i2) @ (i1 @ positions[0] + i2 @ positions[1])
    elif positions:
        fused = positions[0]
    else:
        fused = None
    return len(ids), fused


def main():
    if len(sys.argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    folder = sys.argv[1]
    opts = dict(zip(sys.argv[2::2], sys.argv[3::2]))
    repeat = int(opts.get("--repeat", 10))
    rate_hz = float(opts.get("--rate-hz", 0))
    period = 1.0 / rate_hz if rate_hz > 0 else 0.0
    files = sorted(glob.glob(os.path.join(folder, "*.png")))
    if not files:
        print(f"{folder}: no PNG frames", file=sys.stderr)
        return 1
    frames = [cv2.imread(f, cv2.IMREAD_GRAYSCALE) for f in files]
    detector = make_detector()
    localize(detector, frames[0])  # warm up
    times, markers = [], []
    tick = time.perf_counter()
    for _ in range(repeat):
        for gray in frames:
            if period:
                tick += period
                time.sleep(max(0.0, tick - time.perf_counter()))
            t0 = time.perf_counter()
            n, _ = localize(detector, gray)
            times.append((time.perf_counter() - t0) * 1e3)
            markers.append(n)
    times.sort()
    pick = lambda q: times[min(len(times) - 1, round((len(times) - 1) * q))]
    print(json.dumps({"frames": len(times), "p50_ms": pick(0.5), "p99_ms": pick(0.99),
                      "mean_markers": sum(markers) / len(markers),
                      "opencv": cv2.__version__}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
