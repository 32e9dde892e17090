"""Frames as stored in step rows: encoded image bytes.

CompressedImage bytes are kept exactly as logged. Raw ``sensor_msgs/Image`` messages are
re-encoded losslessly to PNG (8- or 16-bit), or to JPEG when the camera config says so.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..errors import FierceError
from ..ingest.ros_streams import CompressedFrame, RawImage

# encoding -> (dtype, channels, conversion to OpenCV's BGR order or None)
_RAW_ENCODINGS = {
    "rgb8": (np.uint8, 3, cv2.COLOR_RGB2BGR),
    "bgr8": (np.uint8, 3, None),
    "rgba8": (np.uint8, 4, cv2.COLOR_RGBA2BGRA),
    "bgra8": (np.uint8, 4, None),
    "mono8": (np.uint8, 1, None),
    "8UC1": (np.uint8, 1, None),
    "8UC3": (np.uint8, 3, None),
    "mono16": (np.uint16, 1, None),
    "16UC1": (np.uint16, 1, None),
}
JPEG_QUALITY = 95


class ImageError(FierceError, ValueError):
    """A frame that cannot be stored as asked."""


def compressed_format(frame: CompressedFrame) -> str:
    """'jpeg' or 'png' from a CompressedImage format string ('rgb8; jpeg compressed bgr8')."""
    text = frame.format.lower()
    for name in ("png", "jpeg", "jpg"):
        if name in text:
            return "jpeg" if name == "jpg" else name
    if frame.data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if frame.data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    raise ImageError(f"unknown CompressedImage format {frame.format!r}")


def raw_to_array(image: RawImage) -> np.ndarray:
    """A raw Image as an OpenCV array (BGR order for colour)."""
    if image.encoding not in _RAW_ENCODINGS:
        raise ImageError(
            f"raw image encoding {image.encoding!r} has no lossless PNG form "
            f"(supported: {sorted(_RAW_ENCODINGS)})"
        )
    dtype, channels, conversion = _RAW_ENCODINGS[image.encoding]
    itemsize = np.dtype(dtype).itemsize
    expected = image.width * channels * itemsize
    if image.row_bytes < expected or len(image.data) < image.row_bytes * image.height:
        raise ImageError(
            f"raw image of {image.width}x{image.height} {image.encoding} has "
            f"{len(image.data)} bytes, step {image.row_bytes}"
        )
    rows = np.frombuffer(image.data, dtype=np.uint8)[: image.row_bytes * image.height]
    rows = rows.reshape(image.height, image.row_bytes)[:, :expected]
    array = rows.view(dtype).reshape(image.height, image.width, channels)
    if conversion is not None:
        array = cv2.cvtColor(array, conversion)
    return array if channels > 1 else array[:, :, 0]


def encode(frame: CompressedFrame | RawImage, store: str) -> tuple[bytes, str]:
    """Bytes to store and their format ('jpeg' or 'png')."""
    if isinstance(frame, CompressedFrame):
        logged = compressed_format(frame)
        if store in ("as_logged", logged):
            return frame.data, logged
        array = cv2.imdecode(np.frombuffer(frame.data, np.uint8), cv2.IMREAD_UNCHANGED)
        if array is None:
            raise ImageError(f"cannot decode {logged} frame of {len(frame.data)} bytes")
    else:
        array = raw_to_array(frame)
    target = "png" if store == "as_logged" else store
    if target == "jpeg":
        ok, buffer = cv2.imencode(".jpg", array, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    else:
        ok, buffer = cv2.imencode(".png", array, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ImageError(f"OpenCV could not encode a {array.shape} {array.dtype} frame to {target}")
    return buffer.tobytes(), target
