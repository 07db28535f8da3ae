"""The density tile codec: φ ∈ [0, 1] quantised to uint8 or uint16, delta-coded, byte-shuffled, Zstandard.

Quantisation error is at most half a step: 1/510 for u8, 1/131070 for u16. φ is smooth
along a row, so each row is stored as differences to its left neighbour (modulo 2⁸ or 2¹⁶,
PNG's "Sub" filter), and the bytes of each uint16 as two planes (all high bytes, then all
low bytes): the small differences then leave the high plane almost all zero.

On the wire the planes are one Zstandard frame (level 1) that states its size. On mission
tiles it is as small as zlib at level 3 and 5× faster to encode, 3× to decode (``python -m
gammawatch.sitl bench tiles``). A browser inflates deflate only, so the dashboard gets the same
planes in zlib (``deflate_phi``).
"""

from __future__ import annotations

import threading
import zlib

import numpy as np
import zstandard

from .messages import Quant

# big-endian u16: its high bytes make the first plane
_DTYPE: dict[Quant, np.dtype[np.unsignedinteger]] = {Quant.U8: np.dtype(np.uint8), Quant.U16: np.dtype(">u2")}
_LEVELS = {Quant.U8: 255.0, Quant.U16: 65535.0}
_ZSTD_LEVEL = 1  # past 1 the tiles shrink by under 1 % at a fifth more time (bench tiles)
_ZLIB_LEVEL = 3  # the dashboard's: past 3 the tiles shrink by a few per cent at twice the time
# compressor and decompressor contexts are not for two threads at once (Zenoh's callbacks may
# run in several) and cost 4× a tile to make: one of each per thread
_contexts = threading.local()


def _zstd() -> tuple[zstandard.ZstdCompressor, zstandard.ZstdDecompressor]:
    if not hasattr(_contexts, "zstd"):
        _contexts.zstd = (zstandard.ZstdCompressor(level=_ZSTD_LEVEL), zstandard.ZstdDecompressor())
    return _contexts.zstd


class CodecError(ValueError):
    """Tile data that does not decode to the announced shape."""


def step(quant: Quant) -> float:
    """The quantisation step; decoded φ is within half of it of the encoded φ."""
    return 1.0 / _LEVELS[quant]


def encode_phi(phi: np.ndarray, quant: Quant) -> bytes:
    return encode_phi_stack(phi[None], quant)[0]


def encode_phi_stack(phi: np.ndarray, quant: Quant) -> list[bytes]:
    """``encode_phi`` of each block of a ``(k, ny, nx)`` stack, quantised all at once.

    A tick's tiles go through here together: on 32 × 32 tiles, the numpy calls of one
    tile at a time cost more than their arithmetic.
    """
    compressor = _zstd()[0]
    return [compressor.compress(block.tobytes()) for block in filtered_stack(phi, quant)]


def deflate_phi(phi: np.ndarray, quant: Quant) -> bytes:
    """``encode_phi``'s planes in zlib, which a browser's ``DecompressionStream`` inflates."""
    return zlib.compress(filtered_stack(phi[None], quant)[0].tobytes(), _ZLIB_LEVEL)


def quantised(phi: np.ndarray, quant: Quant) -> np.ndarray:
    """φ as the integers a tile carries: two φ a tile cannot tell apart give equal arrays."""
    return np.rint(np.clip(phi, 0.0, 1.0) * _LEVELS[quant]).astype(_DTYPE[quant])


def filtered_stack(phi: np.ndarray, quant: Quant) -> np.ndarray:
    """The bytes the codec compresses, one row per block of a ``(k, ny, nx)`` stack: quantised, each
    row delta-coded, the bytes of each value in planes (the module's docstring)."""
    q = quantised(phi, quant)
    q[:, :, 1:] -= q[:, :, :-1].copy()  # wraps modulo the dtype, undone by a wrapping cumsum
    k = len(q)
    return np.ascontiguousarray(q.reshape(k, -1).view(np.uint8).reshape(k, -1, q.itemsize).transpose(0, 2, 1)).reshape(k, -1)


def decode_phi(data: bytes, shape: tuple[int, int], quant: Quant) -> np.ndarray:
    """φ (float64, ``shape``) from ``encode_phi``'s bytes; never inflates past the expected size."""
    dtype = _DTYPE[quant]
    expected = shape[0] * shape[1] * dtype.itemsize
    try:
        # the frame's own size first: decompress trusts a stated size over max_output_size
        stated = zstandard.frame_content_size(data)
        if stated != expected:
            raise CodecError(f"tile data states {stated} bytes, not the {expected} of shape {shape}")
        raw = _zstd()[1].decompress(data, max_output_size=expected, allow_extra_data=False)
    except zstandard.ZstdError as exc:
        raise CodecError(f"not one Zstandard frame: {exc}") from None
    if len(raw) != expected:
        raise CodecError(f"tile data does not decompress to {expected} bytes for shape {shape}")
    planes = np.frombuffer(raw, dtype=np.uint8).reshape(dtype.itemsize, -1)
    q = np.cumsum(np.ascontiguousarray(planes.T).view(dtype).reshape(shape), axis=1, dtype=dtype)
    return q.astype(np.float64) / _LEVELS[quant]
