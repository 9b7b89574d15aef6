#!/usr/bin/env python3
"""Makes the small test JPEGs of tests/data/jpeg/ and stores the pixel hashes that OpenCV and Pillow
(both on libjpeg-turbo) give for them, for tests/jpeg_opencv.rs.

Files: baseline and progressive x 4:2:0 / 4:2:2 / 4:4:4, one per EXIF orientation 1..8, a grey one.
Hash: SHA-256 of the H x W x 3 RGB bytes (row-major). cv2: cv2.imread(path, IMREAD_COLOR) (applies EXIF
orientation), converted BGR -> RGB. Pillow: ImageOps.exif_transpose(Image.open(path)).convert("RGB").
Also the hash of ../shared/data/orange/orchard_113749.jpg from cv2 (the file itself is not copied).

Rerun: python3 scripts/jpeg_goldens.py   (needs numpy, opencv-python-headless, pillow)
"""

import hashlib
import io
import json
import os

import cv2
import numpy as np
from PIL import Image, ImageOps

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "tests", "data", "jpeg")
SHARED = os.path.join(ROOT, "..", "shared", "data", "orange", "orchard_113749.jpg")


def scene(w, h, seed):
    """A smooth colourful picture with edges and some noise: exercises upsampling and the IDCT."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    r = 128 + 100 * np.sin(x / 7.0) * np.cos(y / 11.0)
    g = 128 + 90 * np.cos((x + y) / 9.0)
    b = 128 + 80 * np.sin(np.hypot(x - w / 2, y - h / 2) / 5.0)
    img = np.stack([r, g, b], axis=-1)
    img[h // 3 : h // 2, w // 4 : w // 2] = [250, 120, 10]  # an orange block: sharp chroma edges
    img += rng.normal(0, 6, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def exif_with_orientation(o):
    ex = Image.Exif()
    ex[0x0112] = o
    return ex.tobytes()


def rgb_hash(rgb):
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    assert rgb.ndim == 3 and rgb.shape[2] == 3
    return hashlib.sha256(rgb.tobytes()).hexdigest()


def cv2_hash(path):
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    assert bgr is not None, path
    return rgb_hash(bgr[:, :, ::-1]), bgr.shape[1], bgr.shape[0]


def pil_hash(path):
    with Image.open(path) as im:
        im = ImageOps.exif_transpose(im).convert("RGB")
        return rgb_hash(np.asarray(im))


def main():
    os.makedirs(OUT, exist_ok=True)
    files = []
    # Odd sizes: partial MCUs at the right and bottom edges.
    base = Image.fromarray(scene(45, 37, 1))
    for prog in (False, True):
        for sub, name in ((2, "420"), (1, "422"), (0, "444")):
            fn = f"{'progressive' if prog else 'baseline'}_{name}.jpg"
            base.save(os.path.join(OUT, fn), quality=85, subsampling=sub, progressive=prog)
            files.append(fn)
    wide = Image.fromarray(scene(40, 24, 2))  # not square, so rotations change the shape
    for o in range(1, 9):
        fn = f"orientation_{o}.jpg"
        wide.save(os.path.join(OUT, fn), quality=90, subsampling=2, exif=exif_with_orientation(o))
        files.append(fn)
    Image.fromarray(scene(33, 21, 3)[:, :, 1]).save(os.path.join(OUT, "grey.jpg"), quality=80)
    files.append("grey.jpg")

    entries = []
    for fn in files:
        p = os.path.join(OUT, fn)
        h_cv, w, h = cv2_hash(p)
        h_pil = pil_hash(p)
        entries.append({"file": fn, "width": w, "height": h, "cv2_sha256": h_cv, "pillow_sha256": h_pil})
        print(f"{fn}: {w}x{h} {os.path.getsize(p)} B cv2==pillow: {h_cv == h_pil}")
    shared = None
    if os.path.exists(SHARED):
        h_cv, w, h = cv2_hash(SHARED)
        shared = {"file": "orange/orchard_113749.jpg", "width": w, "height": h, "cv2_sha256": h_cv,
                  "pillow_sha256": pil_hash(SHARED)}
        print(f"shared {shared}")
    doc = {
        "generator": "scripts/jpeg_goldens.py",
        "opencv": cv2.__version__,
        "pillow": Image.__version__,
        "hash": "sha256 of HxWx3 RGB bytes, EXIF orientation applied",
        "files": entries,
        "shared": shared,
    }
    with open(os.path.join(OUT, "goldens.json"), "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
