"""OpenCV side of bench/features/run.sh: the same prepared images and the same protocol as
shared/examples/bench_vision.rs, single-threaded, then the side-by-side table with ratios."""

import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROTATION_DEGREES = 30.0
SCALE = 0.8
REPEAT_PIXELS = 2.5
REPEAT_SCALE = 1.3
MARGIN = 8.0


def forward(x, y, w, h):
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    c, s = math.cos(math.radians(ROTATION_DEGREES)), math.sin(math.radians(ROTATION_DEGREES))
    dx, dy = x - cx, y - cy
    return cx + SCALE * (c * dx - s * dy), cy + SCALE * (s * dx + c * dy)


def repeatability(a, b, w, h):
    """a, b: arrays of (x, y, sigma)."""
    visible = repeated = 0
    for x, y, sigma in a:
        mx, my = forward(x, y, w, h)
        if mx < MARGIN or my < MARGIN or mx > w - MARGIN or my > h - MARGIN:
            continue
        visible += 1
        if len(b) == 0:
            continue
        d = np.hypot(b[:, 0] - mx, b[:, 1] - my)
        ratio = b[:, 2] / (sigma * SCALE)
        ok = (d <= REPEAT_PIXELS) & (ratio < REPEAT_SCALE) & (ratio > 1 / REPEAT_SCALE)
        repeated += bool(ok.any())
    return repeated / max(visible, 1)


def best_ms(runs, f):
    f()
    times = []
    for _ in range(runs):
        # This thread's CPU time, as the Rust side measures: the machine is shared.
        start = time.thread_time_ns()
        out = f()
        times.append((time.thread_time_ns() - start) / 1e6)
    return min(times), out


def keypoint_array(kps):
    # OpenCV's size is the diameter 2σ of the keypoint's scale.
    return np.array([(k.pt[0], k.pt[1], k.size / 2.0) for k in kps], dtype=np.float64).reshape(-1, 3)


def main():
    out = Path(sys.argv[1])
    cv2.setNumThreads(1)
    vcp = json.loads((out / "vcp.json").read_text())
    sift = cv2.SIFT_create()
    print(f"OpenCV {cv2.__version__}, 1 thread (cv2.setNumThreads(1)); IPP: {cv2.ipp.useIPP()}")
    header = (f"{'image':<16} {'vcp SIFT':>9} {'OpenCV':>8} {'ratio':>6} | {'kpts vcp':>8} {'cv':>6} | "
              f"{'rep vcp':>7} {'cv':>6} | {'Harris vcp':>10} {'cv':>7} {'ratio':>6}")
    print(header)
    for row in vcp["images"]:
        name = row["name"]
        img = cv2.imread(str(out / f"{name}.png"), cv2.IMREAD_GRAYSCALE)
        warped = cv2.imread(str(out / f"{name}_warped.png"), cv2.IMREAD_GRAYSCALE)
        h, w = img.shape
        cv_ms, (kps, _desc) = best_ms(7, lambda: sift.detectAndCompute(img, None))
        kps_w, _ = sift.detectAndCompute(warped, None)
        rep = repeatability(keypoint_array(kps), keypoint_array(kps_w), w, h)
        gray32 = img.astype(np.float32) / 255.0
        harris_ms, _ = best_ms(15, lambda: cv2.cornerHarris(gray32, 3, 3, 0.04))
        print(f"{name:<16} {row['sift_ms']:>6.1f} ms {cv_ms:>5.1f} ms {row['sift_ms'] / cv_ms:>5.2f}x | "
              f"{row['keypoints']:>8} {len(kps):>6} | {100 * row['repeatability']:>6.1f}% {100 * rep:>5.1f}% | "
              f"{row['harris_map_ms']:>7.2f} ms {harris_ms:>4.2f} ms {row['harris_map_ms'] / harris_ms:>5.2f}x")
    for row in vcp["images"]:
        if row.get("kornia_ms") is not None:
            print(f"{row['name']:<16} kornia-imgproc SIFT {row['kornia_ms']:.1f} ms "
                  f"({row['kornia_ms'] / row['sift_ms']:.1f}x vcp), {row['kornia_keypoints']} keypoints")
    p = vcp.get("presence")
    if p:
        best = min(p["brute_s"], p["index_build_s"] + p["index_query_s"])
        cpu = ""
        if p.get("brute_cpu_s") is not None and p.get("index_cpu_s") is not None:
            cpu = (f"; CPU-seconds brute {p['brute_cpu_s']:.2f}, indexed {p['index_cpu_s']:.2f} "
                   f"(÷{p['threads']} = wall on idle cores)")
        print(f"presence 1000 candidates x 1000 images x 300 descriptors on {p['threads']} threads: "
              f"brute {p['brute_s']:.2f} s, indexed {p['index_build_s'] + p['index_query_s']:.2f} s "
              f"(build {p['index_build_s']:.2f} s) wall; best {best:.2f} s{cpu}; bitsets agree: {p['agree']}")


if __name__ == "__main__":
    main()
