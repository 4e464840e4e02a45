#!/usr/bin/env python3
"""The yardstick for the stereo front end: what a practitioner writes with OpenCV in Python.

Single-threaded, as such scripts are: for every stereo pair of a clip archive, decode both
images to gray (OpenCV's libjpeg-turbo), subtract a median background, threshold, label the
connected components, pair left and right blobs along the rows of the rectified pair and
triangulate them. No tracking, no analysis after it.

    pip install opencv-python-headless numpy
    python3 benches/opencv_yardstick.py CLIP.zip

prints the pairs per second; README's Speed section sets it beside `swarmtopo analyze CLIP`.

    python3 benches/opencv_yardstick.py --decode-only CLIP.zip

times OpenCV's decoding alone (libjpeg-turbo for JPEG, straight to gray) of every left image,
one thread, in milliseconds per image: the figure `cargo bench --bench vision -- --clip
CLIP.zip` prints for its own decoder.
"""
import json
import sys
import time
import zipfile

import cv2
import numpy as np

THRESHOLD = 25  # grey levels above the background
MIN_AREA = 4  # pixels
ROW_TOLERANCE = 2.0  # pixels between the left and right centroid rows


def main(path):
    archive = zipfile.ZipFile(path)
    rig = json.loads(archive.read("rig.json"))
    f, baseline = rig["focal_px"], rig["baseline_m"]
    cx, cy = rig["cx"], rig["cy"]
    rotation = np.array(rig["left_to_world"]["rotation"])
    translation = np.array(rig["left_to_world"]["translation"])
    frames = sorted(n.split("/", 1)[1] for n in archive.namelist() if n.startswith("left/"))

    def gray(side, name):
        data = np.frombuffer(archive.read(f"{side}/{name}"), np.uint8)
        return cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)

    started = time.perf_counter()
    sample = frames[:: max(1, len(frames) // 25)]
    background = {
        side: np.median(np.stack([gray(side, n) for n in sample]), axis=0).astype(np.uint8)
        for side in ("left", "right")
    }
    points = 0
    for name in frames:
        blobs = {}
        for side in ("left", "right"):
            diff = cv2.absdiff(gray(side, name), background[side])
            _, mask = cv2.threshold(diff, THRESHOLD, 255, cv2.THRESH_BINARY)
            n, _, stats, centroids = cv2.connectedComponentsWithStats(mask)
            keep = stats[1:, cv2.CC_STAT_AREA] >= MIN_AREA
            blobs[side] = centroids[1:][keep]
        used = set()
        for xl, yl in blobs["left"]:
            best = None
            for j, (xr, yr) in enumerate(blobs["right"]):
                d = xl - xr
                if j in used or d <= 0 or abs(yl - yr) > ROW_TOLERANCE:
                    continue
                if best is None or abs(yl - yr) < best[0]:
                    best = (abs(yl - yr), j, d)
            if best is None:
                continue
            used.add(best[1])
            z = f * baseline / best[2]
            camera = np.array([(xl - cx) * z / f, (yl - cy) * z / f, z])
            _world = rotation @ camera + translation
            points += 1
    elapsed = time.perf_counter() - started
    print(
        f"{len(frames)} pairs, {points} points in {elapsed:.2f} s: "
        f"{len(frames) / elapsed:.1f} pairs/s"
    )


def decode_only(path):
    archive = zipfile.ZipFile(path)
    names = sorted(n for n in archive.namelist() if n.startswith("left/"))
    runs = []
    for _ in range(3):
        started = time.perf_counter()
        for name in names:
            data = np.frombuffer(archive.read(name), np.uint8)
            cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
        runs.append((time.perf_counter() - started) * 1e3 / len(names))
    print(f"{len(names)} images: {sorted(runs)[1]:.2f} ms per image (median of 3)")


if __name__ == "__main__":
    if sys.argv[1] == "--decode-only":
        decode_only(sys.argv[2])
    else:
        main(sys.argv[1])
