"""Random streams of the render stage: independent and order-free per (seed, object, purpose)."""

from __future__ import annotations

import zlib

import numpy as np


def object_rng(seed: int, model_id: int, stream: str) -> np.random.Generator:
    """Independent, order-free random streams per (seed, object, purpose)."""
    return np.random.default_rng([seed, model_id, zlib.crc32(stream.encode())])
