import zlib

import numpy as np
import pytest
import zstandard

from gammawatch.protocol import CodecError, Quant, decode_phi, encode_phi
from gammawatch.protocol.codec import step

ZSTD = zstandard.ZstdCompressor(level=1)
UNSIZED = zstandard.ZstdCompressor(level=1, write_content_size=False)  # a frame that hides its size


@pytest.mark.parametrize("quant", list(Quant))
def test_round_trip_within_half_a_step(quant):
    rng = np.random.default_rng(1)
    phi = rng.uniform(0.0, 1.0, (31, 17))
    phi[0, :3] = [0.0, 1.0, 0.5]
    back = decode_phi(encode_phi(phi, quant), phi.shape, quant)
    assert back.shape == phi.shape
    assert np.abs(back - phi).max() <= step(quant) / 2 + 1e-12
    assert back[0, 0] == 0.0 and back[0, 1] == 1.0


def test_values_outside_the_unit_interval_are_clipped():
    back = decode_phi(encode_phi(np.array([[-0.5, 1.5]]), Quant.U16), (1, 2), Quant.U16)
    assert back.tolist() == [[0.0, 1.0]]


def test_smooth_tiles_compress():
    y, x = np.mgrid[0:32, 0:32]
    phi = 0.3 + 0.001 * x + 0.0005 * y  # regrowing ground: φ changes slowly across a tile
    assert len(encode_phi(phi, Quant.U16)) < 0.6 * phi.size * 2


@pytest.mark.parametrize(
    "data",
    [
        b"not zstd", zlib.compress(b"\0" * 2048), ZSTD.compress(b"\0" * 10), ZSTD.compress(b"\0" * 10_000_000),
        ZSTD.compress(b"\0" * 2048) + b"junk", ZSTD.compress(b"\0" * 2048) * 2,
        UNSIZED.compress(b"\0" * 10_000_000), ZSTD.compress(b"\0" * 2048)[:-3], b"",
    ],
    ids=["garbage", "zlib", "short", "bomb", "trailing", "two-frames", "bomb-unsized", "truncated", "empty"],
)
def test_bad_data_raises_codec_error(data):
    with pytest.raises(CodecError):
        decode_phi(data, (32, 32), Quant.U16)
