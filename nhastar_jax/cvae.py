"""The paper's CVAE (Section IV-B) in Flax NNX, written for one example and vmapped over batches.

Condition encoder  c -> conv16/32/64 (k4, s2, BN, ReLU) -> FC -> c~ (32)
Recognition encoder (c, xi) -> same conv stack -> FC -> mu (32), FC -> log-variance (32)
Decoder (c~, z) -> FC -> deconv 32/16/1 (k4, s2; BN, ReLU between) -> sigmoid -> crop to H x W

The modules are plain NNX modules; training and inference use them functionally through
`nnx.split` / `nnx.merge`, so a single-example forward pass can be `jax.vmap`-ed with
`axis_name="batch"` and BatchNorm takes its statistics across the mapped axis.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx

from nhastar_jax.config import ModelConfig

BATCH_AXIS = "batch"


def encode_condition_image(condition) -> jax.Array:
    """uint8 (H, W) image with values 0..3 -> float32 (H, W, 1) in [0, 1]."""
    return (jnp.asarray(condition, jnp.float32) / 3.0)[..., None]


class ConvStack(nnx.Module):
    """conv (k4, s2, SAME) -> BatchNorm -> ReLU, three times."""

    def __init__(self, in_ch: int, cfg: ModelConfig, rngs: nnx.Rngs):
        chans = (in_ch,) + tuple(cfg.channels)
        k = (cfg.kernel, cfg.kernel)
        self.convs = nnx.List([nnx.Conv(a, b, k, strides=(2, 2), padding="SAME", rngs=rngs)
                               for a, b in zip(chans[:-1], chans[1:])])
        self.norms = nnx.List([nnx.BatchNorm(b, axis_name=BATCH_AXIS, rngs=rngs) for b in chans[1:]])

    def __call__(self, x):
        for conv, norm in zip(self.convs, self.norms):
            x = nnx.relu(norm(conv(x)))
        return x.reshape(-1)


class Decoder(nnx.Module):
    def __init__(self, cfg: ModelConfig, rngs: nnx.Rngs):
        self.cfg = cfg
        bh, bw = cfg.bottleneck_hw
        top = cfg.channels[-1]
        self.fc = nnx.Linear(cfg.code_dim + cfg.latent_dim, bh * bw * top, rngs=rngs)
        outs = tuple(reversed(cfg.channels[:-1])) + (1,)          # 32, 16, 1
        ins = (top,) + outs[:-1]
        k = (cfg.kernel, cfg.kernel)
        self.deconvs = nnx.List([nnx.ConvTranspose(a, b, k, strides=(2, 2), padding="SAME", rngs=rngs)
                                 for a, b in zip(ins, outs)])
        self.norms = nnx.List([nnx.BatchNorm(b, axis_name=BATCH_AXIS, rngs=rngs) for b in outs[:-1]])

    def __call__(self, code, z):
        cfg = self.cfg
        bh, bw = cfg.bottleneck_hw
        x = nnx.relu(self.fc(jnp.concatenate([code, z]))).reshape(bh, bw, cfg.channels[-1])
        for i, deconv in enumerate(self.deconvs):
            x = deconv(x)
            if i < len(self.norms):
                x = nnx.relu(self.norms[i](x))
        return crop(jax.nn.sigmoid(x[..., 0]), cfg.height, cfg.width)


def crop(x: jax.Array, height: int, width: int) -> jax.Array:
    """Stride-2 layers turn 150 x 250 into 152 x 256 on the way back up: keep the first H x W.

    The encoder's SAME padding aligns pixel (0, 0) of every level, so the valid region is the
    top-left corner.
    """
    return x[:height, :width]


class CVAE(nnx.Module):
    def __init__(self, cfg: ModelConfig, rngs: nnx.Rngs):
        self.cfg = cfg
        feat = math.prod(cfg.bottleneck_hw) * cfg.channels[-1]
        self.cond_enc = ConvStack(1, cfg, rngs)
        self.cond_fc = nnx.Linear(feat, cfg.code_dim, rngs=rngs)
        self.rec_enc = ConvStack(2, cfg, rngs)
        self.mu_fc = nnx.Linear(feat, cfg.latent_dim, rngs=rngs)
        self.logvar_fc = nnx.Linear(feat, cfg.latent_dim, rngs=rngs)
        self.decoder = Decoder(cfg, rngs)

    def condition_code(self, c):
        """c: (H, W, 1) -> (code_dim,)"""
        return self.cond_fc(self.cond_enc(c))

    def posterior(self, c, xi):
        """c: (H, W, 1), xi: (H, W) -> mu, logvar (latent_dim,)"""
        h = self.rec_enc(jnp.concatenate([c, xi[..., None]], axis=-1))
        return self.mu_fc(h), self.logvar_fc(h)

    def __call__(self, c, xi, eps):
        """Training pass for one example: reconstruction, mu, logvar."""
        mu, logvar = self.posterior(c, xi)
        z = mu + jnp.exp(0.5 * logvar) * eps
        return self.decoder(self.condition_code(c), z), mu, logvar

    def generate(self, c, z):
        """Test-time pass: only the condition encoder and the decoder."""
        return self.decoder(self.condition_code(c), z)


def example_loss(recon, target, mu, logvar, beta: float, reduction: str = "mean"):
    """Per-example L2 + beta * KL(q(z|c, xi) || N(0, I)); returns (loss, rec, kl)."""
    err = (recon - target) ** 2
    rec = jnp.mean(err) if reduction == "mean" else jnp.sum(err)
    kl = -0.5 * jnp.sum(1.0 + logvar - mu ** 2 - jnp.exp(logvar))
    return rec + beta * kl, rec, kl


def make_model(cfg: ModelConfig, seed: int = 0) -> CVAE:
    return CVAE(cfg, nnx.Rngs(seed))
