"""OpenCV's HOG + linear-SVM people detector as a detector of the interface: the worked example.

A real detector that nobody here wrote: Dalal and Triggs' histogram-of-oriented-gradients descriptor with
the linear SVM OpenCV ships (``cv2.HOGDescriptor_getDefaultPeopleDetector``, trained on upright people in
a 64 x 128 pixel window; inside opencv-python-headless, nothing downloaded). It runs on camera A's full
frames (``input = "camera_a"``) and reports people, mapped to the dataset's ``pedestrian_cyclist`` class.

Its knob is ``upsample``: the frame is enlarged by that factor (bilinear) before the multi-scale search,
and the boxes are divided by it again. The window is 128 px tall, so at ``upsample = 1`` nobody shorter
than about 100-128 px can be found; upsampling by u moves that limit to about 128 / u px of the original
frame, at u**2 times the pixels to search. ``rvd stress specs/stress/hog-people.toml`` measures exactly that
(docs/stress.md).

The window holds a margin around the person (here the person is about 0.71 of its height and 0.48 of
its width: :data:`WINDOW_MARGINS`), so each box is shrunk to the person inside it (``shrink``, default on)
before it is scored at IoU 0.5 against the truth's tight boxes; raw HOG boxes reach a median IoU of only
0.3 with them. So the limit is about 90 / u px of person height (128 / u of window).

Use it as ``--detector rvd.detectors.opencv_hog:people_detector --detector-arg upsample=2``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rvd.detectors.interface import Detections, FramesBatch

#: The margins of HOG's window around the person in it, as fractions of the window's width (each side) and
#: height (top, bottom): fitted on this renderer's pedestrians (the median of matched pairs on two urban
#: drives, 2026-12-22): the person is about 0.71 of the window's height and 0.48 of its width.
WINDOW_MARGINS = (0.26, 0.13, 0.17)


class HogPeopleDetector:
    """``cv2.HOGDescriptor`` with OpenCV's default people SVM on camera A (module docstring).

    ``upsample`` >= 1: the frame's enlargement before the search; ``hit_threshold``: the SVM margin a window
    needs; ``win_stride`` (px) and ``scale`` (the pyramid's step) of ``detectMultiScale``; ``shrink``: boxes to
    the person inside the window."""

    input = "camera_a"
    batch_size = 4

    def __init__(self, upsample: float = 1.0, hit_threshold: float = 0.0, win_stride: int = 8, scale: float = 1.05,
                 shrink: bool = True) -> None:
        import cv2

        if not isinstance(upsample, int | float) or not 1.0 <= float(upsample) <= 4.0:
            raise ValueError(f"upsample: expected a factor in [1, 4], got {upsample!r}")
        if not isinstance(win_stride, int) or win_stride not in (4, 8, 16):
            raise ValueError(f"win_stride: expected 4, 8 or 16 (pixels), got {win_stride!r}")
        if not 1.01 <= float(scale) <= 1.5:
            raise ValueError(f"scale: expected a pyramid step in [1.01, 1.5], got {scale!r}")
        self.upsample = float(upsample)
        self.hit_threshold = float(hit_threshold)
        self.win_stride = int(win_stride)
        self.scale = float(scale)
        self.shrink = bool(shrink)
        self.name = f"hog-x{self.upsample:g}"
        self.classes = {"person": "pedestrian_cyclist"}
        self.trained_on: list[dict[str, Any]] = []  # INRIA's photographs: no drive of this harness
        self._cv2 = cv2
        self._hog = cv2.HOGDescriptor()
        self._hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())

    def describe(self) -> dict[str, Any]:
        return {"upsample": self.upsample, "hit_threshold": self.hit_threshold, "win_stride": self.win_stride,
                "scale": self.scale, "shrink": self.shrink, "opencv": self._cv2.__version__}

    def detect_image(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One (H, W, 3) uint8 RGB image: boxes (n, 4) x1 y1 x2 y2 in its pixels and SVM scores (n,)."""
        cv2 = self._cv2
        gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
        if self.upsample != 1.0:
            gray = cv2.resize(gray, None, fx=self.upsample, fy=self.upsample, interpolation=cv2.INTER_LINEAR)
        rects, weights = self._hog.detectMultiScale(gray, hitThreshold=self.hit_threshold,
                                                    winStride=(self.win_stride, self.win_stride), padding=(8, 8),
                                                    scale=self.scale)
        if len(rects) == 0:
            return np.zeros((0, 4)), np.zeros(0)
        r = np.asarray(rects, dtype=np.float64).reshape(-1, 4) / self.upsample
        boxes = np.stack([r[:, 0], r[:, 1], r[:, 0] + r[:, 2], r[:, 1] + r[:, 3]], axis=1)
        if self.shrink:
            side, top, bottom = WINDOW_MARGINS
            w, h = r[:, 2], r[:, 3]
            boxes = np.stack([boxes[:, 0] + side * w, boxes[:, 1] + top * h, boxes[:, 2] - side * w,
                              boxes[:, 3] - bottom * h], axis=1)
        return boxes, np.asarray(weights, dtype=np.float64).reshape(-1)

    def detect(self, batch: FramesBatch) -> list[Detections]:
        out = []
        for image in batch.camera_a:
            boxes, scores = self.detect_image(image)
            out.append(Detections(boxes, scores, ["person"] * len(scores)))
        return out


def people_detector(upsample: float = 1.0, hit_threshold: float = 0.0, win_stride: int = 8, scale: float = 1.05,
                    shrink: bool = True) -> HogPeopleDetector:
    """The factory (``--detector rvd.detectors.opencv_hog:people_detector``): :class:`HogPeopleDetector`."""
    return HogPeopleDetector(upsample, hit_threshold, win_stride, scale, shrink)
