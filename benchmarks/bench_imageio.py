"""Cost of imageio.read_image's checks, as ratios to OpenCV decoding the same full-size JPEG.

read_image adds to a plain decode at the same reduction: a frame-header parse and
size check (decompression bombs), a whole-stream structure check (truncation and
stray markers, see imageio._jpeg_problem) and a strict decode through
simplejpeg (libjpeg-turbo; every libjpeg warning refuses the file) instead of
cv2.imdecode. Timed alternately with the reference, fastest of several rounds.
Run: .venv/bin/pytest benchmarks/bench_imageio.py -q -s
"""

import cv2
import numpy as np
import pytest

from benchmarks.conftest import interleaved, median_seconds, report
from imgpipe import imageio


@pytest.mark.parametrize("reduction", [1, 2, 8])
def test_read_image_vs_imdecode(benchmark, full_size_pair, reduction):
    cv2.setNumThreads(1)
    cal, _, _ = full_size_pair
    data = cal.read_bytes()
    flags = imageio._cv2_jpeg_flags(reduction)
    target, ref = interleaved(
        lambda: imageio.read_image(cal, reduction=reduction),
        lambda: cv2.imdecode(np.frombuffer(cal.read_bytes(), np.uint8), flags),
    )
    benchmark.pedantic(lambda: imageio.read_image(cal, reduction=reduction), rounds=1, iterations=1)
    report(benchmark, f"read_image_r{reduction}", target, ref, f"imdecode_r{reduction}")
    check = median_seconds(lambda: imageio._jpeg_problem(data))
    benchmark.extra_info["structure_check_s"] = check
    print(f"structure check alone: {check * 1e3:.1f} ms ({len(data) / 1e6:.1f} MB)")
