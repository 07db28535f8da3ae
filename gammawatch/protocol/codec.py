"""The density tile codec: φ ∈ [0, 1] quantised to uint8 or uint16, delta-coded, byte-shuffled, zlib.

Quantisation error is at most half a step: 1/510 for u8, 1/131070 for u16. φ is smooth
along a row, so each row is stored as differences to its left neighbour (modulo 2⁸ or 2¹⁶,
PNG's "Sub" filter), and the bytes of each uint16 as two planes (all high bytes, then all
low bytes): the small differences then leave the high plane almost all zero.
"""

from __future__ import annotations

import zlib

import numpy as np

from .messages import Quant

# big-endian u16: its high bytes make the first plane
_DTYPE: dict[Quant, np.dtype[np.unsignedinteger]] = {Quant.U8: np.dtype(np.uint8), Quant.U16: np.dtype(">u2")}
_LEVELS = {Quant.U8: 255.0, Quant.U16: 65535.0}
_ZLIB_LEVEL = 3  # past 3 the tiles shrink by a few per cent at twice the time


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
    q = np.rint(np.clip(phi, 0.0, 1.0) * _LEVELS[quant]).astype(_DTYPE[quant])
    q[:, :, 1:] -= q[:, :, :-1].copy()  # wraps modulo the dtype, undone by a wrapping cumsum
    k = len(q)
    planes = np.ascontiguousarray(q.reshape(k, -1).view(np.uint8).reshape(k, -1, q.itemsize).transpose(0, 2, 1))
    return [zlib.compress(block.tobytes(), _ZLIB_LEVEL) for block in planes]


def decode_phi(data: bytes, shape: tuple[int, int], quant: Quant) -> np.ndarray:
    """φ (float64, ``shape``) from ``encode_phi``'s bytes; never inflates past the expected size."""
    dtype = _DTYPE[quant]
    expected = shape[0] * shape[1] * dtype.itemsize
    inflater = zlib.decompressobj()
    try:
        raw = inflater.decompress(data, expected)
    except zlib.error as exc:
        raise CodecError(f"not zlib data: {exc}") from None
    if len(raw) != expected or inflater.unconsumed_tail or inflater.unused_data or not inflater.eof:
        raise CodecError(f"tile data does not inflate to {expected} bytes for shape {shape}")
    planes = np.frombuffer(raw, dtype=np.uint8).reshape(dtype.itemsize, -1)
    q = np.cumsum(np.ascontiguousarray(planes.T).view(dtype).reshape(shape), axis=1, dtype=dtype)
    return q.astype(np.float64) / _LEVELS[quant]
