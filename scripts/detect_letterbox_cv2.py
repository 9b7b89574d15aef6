#!/usr/bin/env python3
"""Letterbox an image as the upstream YOLO code does, for tests/detect_letterbox.rs.

Usage: detect_letterbox_cv2.py IMAGE W H centre|bottom-right OUT.f32
Writes the padded image as float32 HWC RGB 0..255 (raw, little-endian). `centre` is YOLOv5's
utils.augmentations.letterbox (auto=False); `bottom-right` is YOLOX's data_augment.preproc.
"""
import sys

import cv2
import numpy as np


def yolov5_letterbox(im, new_shape):
    shape = im.shape[:2]
    r = min(new_shape[0] / shape[0], new_shape[1] / shape[1])
    new_unpad = int(round(shape[1] * r)), int(round(shape[0] * r))
    dw, dh = (new_shape[1] - new_unpad[0]) / 2, (new_shape[0] - new_unpad[1]) / 2
    if shape[::-1] != new_unpad:
        im = cv2.resize(im, new_unpad, interpolation=cv2.INTER_LINEAR)
    top, bottom = int(round(dh - 0.1)), int(round(dh + 0.1))
    left, right = int(round(dw - 0.1)), int(round(dw + 0.1))
    return cv2.copyMakeBorder(im, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(114, 114, 114))


def yolox_preproc(img, input_size):
    padded = np.ones((input_size[0], input_size[1], 3), dtype=np.uint8) * 114
    r = min(input_size[0] / img.shape[0], input_size[1] / img.shape[1])
    resized = cv2.resize(img, (int(img.shape[1] * r), int(img.shape[0] * r)), interpolation=cv2.INTER_LINEAR)
    padded[: int(img.shape[0] * r), : int(img.shape[1] * r)] = resized.astype(np.uint8)
    return padded


def main():
    path, w, h, align, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5]
    img = cv2.cvtColor(cv2.imread(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    res = yolov5_letterbox(img, (h, w)) if align == "centre" else yolox_preproc(img, (h, w))
    assert res.shape == (h, w, 3), res.shape
    res.astype("<f4").tofile(out)


if __name__ == "__main__":
    main()
