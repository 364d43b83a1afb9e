"""The paper's CVAE (Section IV-B) in Flax NNX, written for one example and vmapped over batches.

Condition encoder  c -> conv16/32/64 (k4, s2, BN, ReLU) -> FC -> c~ (32)
Recognition encoder (c, xi) -> same conv stack -> FC -> mu (32), FC -> log-variance (32)
Prior p(z | c): N(0, I) (the paper's)
Decoder (c~, z) -> FC -> deconv 32/16/1 (k4, s2; BN, ReLU between) -> logits -> crop to H x W
        (with output_stride 2: deconv 32/1, a map of H/2 x W/2 pixels)

The modules are plain NNX modules; training and inference use them functionally through
`nnx.split` / `nnx.merge`, so a single-example forward pass can be `jax.vmap`-ed with
`axis_name="batch"` and BatchNorm takes its statistics across the mapped axis. The network's
topology (`conv_levels`, `code_of`, `decoder_logits`, `activation`) is written once, over layer
callables: the modules pass their layers, the test-time pass (`inference`) its folded ops.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx

from nhastar_jax.config import ModelConfig

BATCH_AXIS = "batch"


def lecun_normal(key, shape, dtype=jnp.float32) -> jax.Array:
    """Flax's default kernel initializer (`nnx.initializers.lecun_normal()`), bit for bit, with
    its draw made flat and then reshaped. The values are the same (JAX's partitionable threefry
    numbers the draws by their flat index), but XLA:CPU compiles a draw over a 4-D kernel shape
    in ~1.5-3 s and a flat one in ~0.4 s, and a model has a dozen kernel shapes: building a
    model went from ~17 s to a few (tests/test_cvae.py checks the parity)."""
    shape = tuple(int(d) for d in shape)
    fan_in = math.prod(shape[:-1])          # receptive field x input features (in_axis -2, out_axis -1)
    variance = jnp.array(1.0 / fan_in, dtype=dtype)
    stddev = jnp.sqrt(variance) / jnp.array(.87962566103423978, dtype)
    draw = jax.random.truncated_normal(key, -2, 2, (math.prod(shape),), dtype)
    return (draw * stddev).reshape(shape)


def encode_condition_image(condition) -> jax.Array:
    """uint8 (H, W) image with values 0..3 -> float32 (H, W, 1) in [0, 1]."""
    return (jnp.asarray(condition, jnp.float32) / 3.0)[..., None]


def activation(cfg: ModelConfig):
    """The nonlinearity after every hidden layer. The Flax modules and the test-time pass
    (`inference`) both take it from here, with the topology below: an activation option is
    a change here only."""
    return jax.nn.relu


def conv_levels(x, layers, act) -> list:
    """The convolution stack's topology: act(norm(conv(x))) for each (conv, norm) of `layers`;
    every level's output, finest first. The layers are callables: Flax modules in training,
    the folded test-time ops in `inference`."""
    out = []
    for conv, norm in layers:
        x = act(norm(conv(x)))
        out.append(x)
    return out


def code_of(c, layers, fc, act):
    """The condition encoder's topology on one example: c (H, W, 1) -> (code_dim,)."""
    return fc(conv_levels(c, layers, act)[-1].reshape(-1))


def decoder_logits(code, z, fc, layers, act, cfg: ModelConfig):
    """The decoder's topology on one example: act(fc([code, z])) reshaped to the bottleneck,
    act(norm(deconv(x))) for every (deconv, norm) of `layers` but the last, whose deconv gives
    the logits (its norm is not used), cropped to the output grid (cfg.output_hw)."""
    bh, bw = cfg.bottleneck_hw
    x = act(fc(jnp.concatenate([code, z]))).reshape(bh, bw, cfg.channels[-1])
    *hidden, (last, _) = layers
    for deconv, norm in hidden:
        x = act(norm(deconv(x)))
    return crop(last(x)[..., 0], *cfg.output_hw)


class ConvStack(nnx.Module):
    """conv (k4, s2, SAME) -> BatchNorm -> activation, once per entry of cfg.channels."""

    def __init__(self, in_ch: int, cfg: ModelConfig, rngs: nnx.Rngs):
        self.cfg = cfg
        chans = (in_ch,) + tuple(cfg.channels)
        k = (cfg.kernel, cfg.kernel)
        self.convs = nnx.List([nnx.Conv(a, b, k, strides=(2, 2), padding="SAME", kernel_init=lecun_normal,
                                        rngs=rngs)
                               for a, b in zip(chans[:-1], chans[1:])])
        self.norms = nnx.List([nnx.BatchNorm(b, momentum=cfg.bn_momentum, axis_name=BATCH_AXIS, rngs=rngs) for b in chans[1:]])

    def __call__(self, x):
        return self.levels(x)[-1].reshape(-1)

    def levels(self, x) -> list:
        """Every layer's output (after the activation), finest first: (H/2, W/2, c1), ..., the bottleneck."""
        return conv_levels(x, list(zip(self.convs, self.norms)), activation(self.cfg))


class Decoder(nnx.Module):
    """(code, z) -> logits of the map on the output grid (cfg.output_hw)."""

    def __init__(self, cfg: ModelConfig, rngs: nnx.Rngs):
        self.cfg = cfg
        bh, bw = cfg.bottleneck_hw
        top = cfg.channels[-1]
        self.fc = nnx.Linear(cfg.code_dim + cfg.latent_dim, bh * bw * top, kernel_init=lecun_normal, rngs=rngs)
        # Mirror of the encoder (32, 16, 1); output_stride 2 drops the last upsampling.
        n_up = len(cfg.channels) - int(math.log2(cfg.output_stride))
        outs = tuple(reversed(cfg.channels[:-1]))[:n_up - 1] + (1,)
        ins = (top,) + outs[:-1]
        k = (cfg.kernel, cfg.kernel)
        self.deconvs = nnx.List([nnx.ConvTranspose(a, b, k, strides=(2, 2), padding="SAME", kernel_init=lecun_normal,
                                                    rngs=rngs)
                                 for a, b in zip(ins, outs)])
        self.norms = nnx.List([nnx.BatchNorm(b, momentum=cfg.bn_momentum, axis_name=BATCH_AXIS, rngs=rngs) for b in outs[:-1]])

    def __call__(self, code, z):
        norms = list(self.norms) + [None]               # the last deconv gives the logits
        return decoder_logits(code, z, self.fc, list(zip(self.deconvs, norms)), activation(self.cfg), self.cfg)


def crop(x: jax.Array, height: int, width: int) -> jax.Array:
    """Stride-2 layers turn 150 x 250 into 152 x 256 on the way back up: keep the first H x W.

    The encoder's SAME padding aligns pixel (0, 0) of every level, so the valid region is the
    top-left corner.
    """
    return x[:height, :width]


def soft_target(trace: jax.Array, sigma_px: float) -> jax.Array:
    """(H, W) binary trace -> exp(-d^2 / (2 sigma^2)), d the pixel distance to the trace.

    A grey-value dilation with a Gaussian structuring element, which is separable: the max
    over rows of weighted column shifts of the max over columns. Exact for sigma_px > 0
    (up to a 3-sigma radius, beyond which the target is 0).
    """
    x = jnp.asarray(trace, jnp.float32)
    if sigma_px <= 0:
        return x
    r = int(math.ceil(3.0 * sigma_px))
    h, w = x.shape
    for axis, n in ((1, w), (0, h)):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (r, r)
        xp = jnp.pad(x, pad)
        out = x
        for d in range(-r, r + 1):
            wgt = math.exp(-d * d / (2.0 * sigma_px ** 2))
            out = jnp.maximum(out, wgt * jax.lax.slice_in_dim(xp, r + d, r + d + n, axis=axis))
        x = out
    return x


def to_map(out: jax.Array, cfg: ModelConfig) -> jax.Array:
    """Decoder output grid -> (H, W) map on the scenario grid (each output pixel repeated)."""
    s = cfg.output_stride
    if s > 1:
        out = jnp.repeat(jnp.repeat(out, s, axis=0), s, axis=1)
    return out[:cfg.height, :cfg.width]


def target_on_output(xi: jax.Array, cfg: ModelConfig) -> jax.Array:
    """(H, W) target -> the decoder's output grid: the max over each stride x stride block."""
    s = cfg.output_stride
    if s == 1:
        return xi
    oh, ow = cfg.output_hw
    pad = jnp.pad(xi, ((0, oh * s - xi.shape[0]), (0, ow * s - xi.shape[1])))
    return pad.reshape(oh, s, ow, s).max(axis=(1, 3))


class CVAE(nnx.Module):
    def __init__(self, cfg: ModelConfig, rngs: nnx.Rngs):
        self.cfg = cfg
        feat = math.prod(cfg.bottleneck_hw) * cfg.channels[-1]
        self.cond_enc = ConvStack(1, cfg, rngs)
        self.cond_fc = nnx.Linear(feat, cfg.code_dim, kernel_init=lecun_normal, rngs=rngs)
        self.rec_enc = ConvStack(2, cfg, rngs)
        self.mu_fc = nnx.Linear(feat, cfg.latent_dim, kernel_init=lecun_normal, rngs=rngs)
        self.logvar_fc = nnx.Linear(feat, cfg.latent_dim, kernel_init=lecun_normal, rngs=rngs)
        self.decoder = Decoder(cfg, rngs)

    def condition_code(self, c):
        """c: (H, W, 1) -> (code_dim,)"""
        enc = self.cond_enc
        return code_of(c, list(zip(enc.convs, enc.norms)), self.cond_fc, activation(self.cfg))

    def posterior(self, c, xi):
        """c: (H, W, 1), xi: (H, W) -> mu, logvar (latent_dim,)"""
        h = self.rec_enc(jnp.concatenate([c, xi[..., None]], axis=-1))
        return self.mu_fc(h), cap_logvar(self.logvar_fc(h), self.cfg.logvar_max)

    def __call__(self, c, xi, eps):
        """Training pass for one example: decoder output (logits) from z ~ q(z | c, xi), mu, logvar."""
        mu, logvar = self.posterior(c, xi)
        return self.decoder(self.condition_code(c), mu + jnp.exp(0.5 * logvar) * eps), mu, logvar

    def generate(self, c, z):
        """Test-time pass: only the condition encoder and the decoder; probabilities on the
        output grid (z ~ N(0, I), the paper's prior)."""
        return jax.nn.sigmoid(self.decoder(self.condition_code(c), z))


def cap_logvar(raw, b: float):
    """b - softplus(b - raw): linear below b, smoothly capped at b (see ModelConfig.logvar_max)."""
    return b - jax.nn.softplus(b - raw)


def example_loss(logits, target, mu, logvar, cfg: ModelConfig):
    """Per-example reconstruction + beta * KL(q(z|c, xi) || N(0, I)); returns (loss, rec, kl).

    `target` is on the decoder's output grid, in [0, 1]. "l2" is the squared error of the
    probabilities (the paper's), "bce" the binary cross-entropy of the logits. `kl` is the true
    KL; the loss counts each latent dimension's KL only above cfg.free_bits nats.
    """
    rec = reconstruction(logits, target, cfg)
    kl_dims = 0.5 * (jnp.exp(logvar) + mu ** 2 - 1.0 - logvar)
    kl = jnp.sum(kl_dims)
    kl_term = jnp.sum(jnp.maximum(kl_dims, cfg.free_bits)) if cfg.free_bits > 0 else kl
    return rec + cfg.beta * kl_term, rec, kl


def reconstruction(logits, target, cfg: ModelConfig):
    """The reconstruction term of one example (see `example_loss`)."""
    if cfg.loss == "l2":
        err = (jax.nn.sigmoid(logits) - target) ** 2
    else:
        log_p, log_not_p = jax.nn.log_sigmoid(logits), jax.nn.log_sigmoid(-logits)
        err = -(target * log_p + (1.0 - target) * log_not_p)
    return jnp.mean(err) if cfg.rec_reduction == "mean" else jnp.sum(err)


def make_model(cfg: ModelConfig, seed: int = 0) -> CVAE:
    return CVAE(cfg, nnx.Rngs(seed))
