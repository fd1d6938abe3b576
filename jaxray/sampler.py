"""Per-sample random streams: counter-based uniforms indexed by (sample, stream, dimension).

Every sample's numbers depend only on the pass key, the sample's global index and the stream
(bounce) number, never on how a batch is split over devices or blocks, so the same seed gives the
same image on any device count. ``jax.random`` (threefry) is used once per call, to turn the pass
key into a 32-bit seed; the per-sample numbers come from a 32-bit integer hash (Wellons's
"lowbias32", bias 0.17 of an ideal avalanche), nested over seed, sample index, stream and
dimension. That is ~8 integer ops per number instead of a threefry block per fold-in: measured on
the Cornell box path tracer (2 cores) it made a full render ~15% faster.
"""

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int, PRNGKeyArray

_GOLDEN = 0x9E3779B9


def _lowbias32(x):
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def uniforms(
    key: PRNGKeyArray, index: Int[Array, " N"], stream, dims: int
) -> Float[Array, "N dims"]:
    """(N, dims) float32 uniforms in [0, 1) for samples ``index`` of stream ``stream`` (an int, a
    traced int scalar, e.g. the bounce number, or one stream per sample, shape (N,))."""
    seed = jax.random.bits(key, (), jnp.uint32)
    s = jnp.asarray(stream).astype(jnp.uint32)
    base = _lowbias32(_lowbias32(index.astype(jnp.uint32) ^ seed) + s * jnp.uint32(_GOLDEN))
    out = [
        _lowbias32(base + jnp.uint32((0x85EBCA6B * (d + 1)) & 0xFFFFFFFF)) for d in range(dims)
    ]
    # 24 high bits -> exactly representable float32 in [0, 1)
    return jnp.stack([(h >> 8).astype(jnp.float32) * (1.0 / (1 << 24)) for h in out], axis=-1)
