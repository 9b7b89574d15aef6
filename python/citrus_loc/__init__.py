"""citrus-loc: ripe citrus in orchard RGB-D frames, located in 3D (Hou et al. 2022).

A numpy-first binding of the Rust crate ``citrus-loc``:

>>> import citrus_loc as cl
>>> cam = cl.Camera(fx=1060.0, fy=1060.0, cx=959.5, cy=539.5, width=1920, height=1080)
>>> pipe = cl.Pipeline(backend="auto")            # colour proposals without a model
>>> res = pipe.run(rgb, depth_mm, cam)            # doctest: +SKIP
>>> res.to_dict()                                 # doctest: +SKIP  (the frame JSON, citrus-loc.frame/1)

Arrays: ``rgb`` is H x W x 3 uint8 in RGB order; ``depth`` H x W uint16 or float32 millimetres
(NaN or 0 = missing). Bad input raises ``ValueError`` naming the argument; model and GPU failures
raise ``RuntimeError``.
"""

from ._native import (
    SCHEMA,
    Camera,
    FrameResult,
    Fruit,
    Location,
    Pipeline,
    Segment,
    Tracker,
    __version__,
    load_rgb,
    read_depth,
    restore,
    segment,
)

__all__ = [
    "SCHEMA",
    "Camera",
    "FrameResult",
    "Fruit",
    "Location",
    "Pipeline",
    "Segment",
    "Tracker",
    "__version__",
    "load_rgb",
    "read_depth",
    "restore",
    "segment",
]
