"""The CVAE's test-time pass as plain functions over weights prepared once at load.

`cvae.CVAE.generate` is the reference: the same function, written for training (BatchNorm
modules, Flax's convolution layers). Both run one definition of the network's topology
(`cvae.conv_levels`, `cvae.code_of`, `cvae.decoder_logits`, `cvae.activation`): the modules
pass their layers to it, this pass its ops, so an activation option or a change of the
layers' order is written once. At test time BatchNorm is a fixed affine map, so
`prepare` folds it into the layer before it, and the layers are rewritten in the forms that
XLA:CPU runs fastest at batch 1 (measured on this 2-core machine, one thread, the 150 x 250
lot; the whole pass takes 0.77-0.83 of the Flax modules' time, `scripts/bench_inference.py`):

* the first convolution (one input channel) as patches @ kernel: XLA's convolution for one
  input channel is ~2x slower than the 16-column matmul;
* the condition encoder's FC with its kernel stored transposed (code_dim, features), a
  row-contiguous matrix-vector product (~1.7x faster than the (features, code_dim) layout);
* the last transposed convolution (k4, s2, SAME, one output channel) as one matmul to the
  16 kernel taps followed by the four output phases' shifted sums (the "sub-pixel" form):
  out[2i + a] takes taps {0, 2} of input rows {i - 1, i} for a = 0 and taps {1, 3} of rows
  {i, i + 1} for a = 1 (`jax.lax.conv_transpose` with SAME padding pads the dilated input by
  2 on each side); ~2x faster than XLA's transposed convolution for that shape, while for
  16 or 32 output channels XLA's is as fast as any rewrite tried (sub-pixel matmul, four
  2 x 2 convolutions, one 3 x 3 convolution to 4 x cout channels).

Every rewrite is the same linear map; `tests/test_inference.py` checks the whole pass against
the Flax modules on random weights and on the shipped models.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from nhastar_jax import world
from nhastar_jax.config import ModelConfig

_DN = ("NHWC", "HWIO", "NHWC")


def _fold(kernel, bias, norm, stat, eps: float = 1e-5):
    """A layer followed by eval-mode BatchNorm -> one layer (kernel scaled per output channel);
    eps is nnx.BatchNorm's default, which `cvae` uses."""
    s = np.asarray(norm["scale"]) / np.sqrt(np.asarray(stat["var"]) + eps)
    return (np.asarray(kernel) * s).astype(np.float32), \
        ((np.asarray(bias) - np.asarray(stat["mean"])) * s + np.asarray(norm["bias"])).astype(np.float32)


def prepare(params: dict, stats: dict, cfg: ModelConfig) -> dict:
    """Pure dicts of a model's parameters and BatchNorm statistics -> the test-time weights
    (float32 NumPy arrays; only the condition encoder and the decoder)."""
    enc, dec = params["cond_enc"], params["decoder"]
    convs = [_fold(enc["convs"][i]["kernel"], enc["convs"][i]["bias"], enc["norms"][i],
                   stats["cond_enc"]["norms"][i]) for i in range(len(cfg.channels))]
    deconvs = []
    n_dec = len(dec["deconvs"])
    for i in range(n_dec):
        k, b = dec["deconvs"][i]["kernel"], dec["deconvs"][i]["bias"]
        if i < n_dec - 1:
            k, b = _fold(k, b, dec["norms"][i], stats["decoder"]["norms"][i])
        deconvs.append((np.asarray(k, np.float32), np.asarray(b, np.float32)))
    return {
        "convs": [(np.ascontiguousarray(k), b) for k, b in convs],
        "cond_fc": (np.ascontiguousarray(np.asarray(params["cond_fc"]["kernel"], np.float32).T),
                    np.asarray(params["cond_fc"]["bias"], np.float32)),
        "dec_fc": (np.asarray(dec["fc"]["kernel"], np.float32), np.asarray(dec["fc"]["bias"], np.float32)),
        "deconvs": deconvs,
    }


def _conv_one_channel(kernel, bias, x):
    """(H, W, 1) -> (ceil(H/2), ceil(W/2), cout): conv (k, s2, SAME) of one input channel, as a
    matmul of the k * k shifts, padded as SAME pads.

    For an even k the shifts come from the input rearranged into 2 x 2 blocks (space to
    depth: (H', W', 4)), from which tap (2R + a, 2C + b) is block shift (R, C), phase (a, b):
    (k/2)^2 contiguous slices instead of k^2 strided ones (k 4 on the 150 x 250 lot: 0.22
    against 0.48 ms, measured 2026-12-21; XLA's convolution takes 0.75 ms)."""
    x = x[..., 0]
    h, w = x.shape
    k = kernel.shape[0]
    ho, wo = -(-h // 2), -(-w // 2)
    ph, pw = max(2 * (ho - 1) + k - h, 0), max(2 * (wo - 1) + k - w, 0)
    if k % 2:
        xp = jnp.pad(x, ((ph // 2, ph - ph // 2), (pw // 2, pw - pw // 2)))
        cols = jnp.stack([xp[r:r + 2 * ho:2, c:c + 2 * wo:2] for r in range(k) for c in range(k)], -1)
        return cols @ kernel.reshape(k * k, -1) + bias
    m = k // 2
    hb, wb = ho + m - 1, wo + m - 1               # blocks that hold every tap of every output
    xp = jnp.pad(x, ((ph // 2, 2 * hb - h - ph // 2), (pw // 2, 2 * wb - w - pw // 2)))
    blocks = xp.reshape(hb, 2, wb, 2).transpose(0, 2, 1, 3).reshape(hb, wb, 4)
    cols = jnp.concatenate([blocks[r:r + ho, c:c + wo] for r in range(m) for c in range(m)], -1)
    taps = kernel.reshape(m, 2, m, 2, -1).transpose(0, 2, 1, 3, 4).reshape(k * k, -1)
    return cols @ taps + bias


def _conv(kernel, bias, x):
    """(H, W, cin) -> conv (k, s2, SAME): XLA's own."""
    return jax.lax.conv_general_dilated(x[None], kernel, (2, 2), "SAME", dimension_numbers=_DN)[0] + bias


def _deconv(kernel, bias, x):
    """(H, W, cin) -> (2H, 2W, cout): ConvTranspose k4 s2 SAME.

    With one output channel (and kernel 4), as one matmul to the 16 kernel taps and the four
    output phases' shifted sums (see the module docstring); with more, XLA's own transposed
    convolution, which is as fast as any rewrite measured for those shapes. Written for one
    example: `decode` maps it over the samples.
    """
    h, w, cin = x.shape
    cout = kernel.shape[-1]
    if cout > 1 or kernel.shape[:2] != (4, 4):
        return jax.lax.conv_transpose(x[None], kernel, (2, 2), "SAME", dimension_numbers=_DN)[0] + bias
    taps = kernel.reshape(16, cin).T                            # (cin, 16): tap r * 4 + c
    p = (x.reshape(h * w, cin) @ taps).reshape(h, w, 4, 4)
    p = jnp.pad(p, ((1, 1), (1, 1), (0, 0), (0, 0)))            # rows/cols i - 1, i + 1
    # (tap, start in the padded array) per output phase: phase 0 <- tap 0 of row i - 1 and
    # tap 2 of row i; phase 1 <- tap 1 of row i and tap 3 of row i + 1 (row i is index i + 1)
    pairs = {0: ((0, 0), (2, 1)), 1: ((1, 1), (3, 2))}
    phases = []
    for a in (0, 1):
        row = []
        for b in (0, 1):
            acc = 0.0
            for tr, orow in pairs[a]:
                for tc, ocol in pairs[b]:
                    acc = acc + p[orow:orow + h, ocol:ocol + w, tr, tc]
            row.append(acc)
        phases.append(jnp.stack(row, axis=-1))                  # (h, w, 2[b])
    out = jnp.stack(phases, axis=1)                             # (h, 2[a], w, 2[b])
    return out.reshape(2 * h, 2 * w, 1) + bias


def _identity(x):
    return x


def _layers(op, weights, first=None):
    """Folded (kernel, bias) pairs -> `cvae`'s (layer, norm) callables: the norm is folded in."""
    ops = [first or op] + [op] * (len(weights) - 1)
    return [(functools.partial(f, k, b), _identity) for f, (k, b) in zip(ops, weights)]


def condition_code(weights: dict, condition, cfg: ModelConfig) -> jax.Array:
    """uint8 (H, W) condition image -> (code_dim,); `cvae.CVAE.condition_code` in eval mode,
    the same topology (`cvae.code_of`) over the folded ops."""
    # imported here, not at the top: `guidance` imports this module and must not pull in
    # cvae's training imports (optax; tests/test_motion.py checks it)
    from nhastar_jax import cvae
    kt, b = weights["cond_fc"]
    return cvae.code_of(cvae.encode_condition_image(condition), _layers(_conv, weights["convs"], _conv_one_channel),
                        lambda h: kt @ h + b, cvae.activation(cfg))


def decode(weights: dict, code, z, cfg: ModelConfig) -> jax.Array:
    """(code_dim,), (K, latent_dim) -> (K, oh, ow) logits on the decoder's output grid:
    `cvae.Decoder`'s topology (`cvae.decoder_logits`) over the folded ops, mapped over z."""
    from nhastar_jax import cvae
    k, b = weights["dec_fc"]
    layers = _layers(_deconv, weights["deconvs"])
    act = cvae.activation(cfg)
    return jax.vmap(lambda zi: cvae.decoder_logits(code, zi, lambda v: v @ k + b, layers, act, cfg))(z)


def condition_image(occupancy, start, goal, origin_xy, resolution_m):
    """`world.condition_image` in JAX, for a query whose obstacle raster map building made:
    (H, W) uint8 0/1 raster, (3,) start and goal poses, (2,) origin, pixel size -> (H, W) uint8
    condition image (2 start arrow, 3 goal arrow, the goal drawn last). Each arrow is burnt in
    a fixed window around its pose that holds all of it (the arrow reaches 2.8 m from the
    pose, the window 3 m), so the shapes are static; the same pixels as the NumPy drawing
    (tests/test_inference.py), in float32."""
    img = jnp.asarray(occupancy, jnp.uint8)
    for pose, value in ((start, 2), (goal, 3)):
        img = _burn_arrow(img, jnp.asarray(pose, jnp.float32), value,
                          jnp.asarray(origin_xy, jnp.float32), resolution_m)
    return img


def _burn_arrow(img, pose, value: int, origin, res):
    h, w = img.shape
    pad = world.ARROW_LENGTH_M + world.ARROW_HEAD_M + world.ARROW_RADIUS_M
    win = int(np.ceil(2 * pad / res)) + 2          # res: a Python float (static)
    win_r, win_c = min(win, h), min(win, w)
    x, y, th = pose[0], pose[1], pose[2]
    tip = jnp.stack([x + world.ARROW_LENGTH_M * jnp.cos(th), y + world.ARROW_LENGTH_M * jnp.sin(th)])
    segs = [(jnp.stack([x, y]), tip)]
    for barb in (world.ARROW_BARB_RAD, -world.ARROW_BARB_RAD):
        segs.append((tip, tip + world.ARROW_HEAD_M * jnp.stack([jnp.cos(th + barb), jnp.sin(th + barb)])))
    c0 = jnp.clip(jnp.floor((x - pad - origin[0]) / res).astype(jnp.int32), 0, w - win_c)
    r0 = jnp.clip(jnp.floor((y - pad - origin[1]) / res).astype(jnp.int32), 0, h - win_r)
    px = (origin[0] + ((c0 + jnp.arange(win_c)) + 0.5) * res)[None, :]
    py = (origin[1] + ((r0 + jnp.arange(win_r)) + 0.5) * res)[:, None]
    mask = jnp.hypot(px - x, py - y) <= world.ARROW_RADIUS_M
    for a, b in segs:
        d = b - a
        t = jnp.clip(((px - a[0]) * d[0] + (py - a[1]) * d[1]) / (d @ d), 0.0, 1.0)
        mask |= jnp.hypot(px - a[0] - t * d[0], py - a[1] - t * d[1]) <= 0.5 * world.ARROW_THICKNESS_M
    window = jax.lax.dynamic_slice(img, (r0, c0), (win_r, win_c))
    return jax.lax.dynamic_update_slice(img, jnp.where(mask, jnp.uint8(value), window), (r0, c0))


def make_arrows(resolution_m: float):
    """`condition_image` jitted for one pixel size: ((H, W) uint8 obstacle raster on the
    device, (3,) start, (3,) goal, (2,) origin) -> the query's condition image, to feed a
    `make_sampler` sampler. A query then transfers two poses instead of drawing its arrows in
    NumPy and sending the image (0.4 + 0.2 ms of a paper-lot query, measured). A call of its
    own, not part of the sampler's: inside the network's executable the same arrows cost
    ~0.25 ms more, an optimisation barrier or not (measured, 2026-12-16), against ~0.05 ms."""
    return jax.jit(lambda occupancy, start, goal, origin: condition_image(occupancy, start, goal, origin,
                                                                          resolution_m))


@functools.lru_cache(maxsize=64)
def query_key(seed: int) -> jax.Array:
    """A `make_sampler` sampler's PRNG key for a query seed, made once per seed (the Guide's
    and the inference process's): `jax.random.key` is a small computation of its own, ~0.5 ms
    at a query's first call on caches a plan has just used (measured 2026-12-21, paper lot),
    ~0.03 ms warm; the key itself never changes."""
    return jax.random.key(seed)


def make_sampler(cfg: ModelConfig, num_samples: int, temperature: float = 1.0):
    """Jitted test-time sampler: (weights from `prepare`, condition (H, W) uint8, key) -> (H, W)
    map, the mean of `num_samples` decodings with z ~ N(0, t^2 I) (t the temperature), each
    output pixel repeated stride x stride. The same function as `guidance.make_sampler` (the
    Flax reference), faster."""
    from nhastar_jax import cvae     # at call time, as in `condition_code`

    def sample_one(weights, condition, key):
        code = condition_code(weights, condition, cfg)
        z = temperature * jax.random.normal(key, (num_samples, cfg.latent_dim))
        # the barrier keeps XLA from fusing the mean into the last layer's phase sums, which
        # recomputes them (K = 4, 0.1 m decoder: 12.6 -> 9.9 ms, measured)
        logits = jax.lax.optimization_barrier(decode(weights, code, z, cfg))
        return cvae.to_map(jax.nn.sigmoid(logits).mean(axis=0), cfg)

    return jax.jit(sample_one)


def device_weights(model) -> dict:
    """A `checkpoint.LoadedModel` -> its test-time weights on the device (made once per load)."""
    from flax import nnx
    return jax.device_put(prepare(nnx.to_pure_dict(model.params), nnx.to_pure_dict(model.stats),
                                  model.config))
