"""A PTv3-style point transformer in Flax (after Wu et al., "Point Transformer V3", CVPR 2024).

Input: a batch of clouds in the camera frame (metres) with per-point RGB + normal; output per-point
features F. The cloud is centred on the mean of its points first, so F does not depend on where the
object sits in front of the camera (the stem sees the centred xyz; grids are centred the same way).

U-Net of L levels; level s holds N / pooling_stride**s points and grid cells of grid_size * 2**s:

    stem (Dense, LN, GELU)
    encoder: level 0 blocks, [pool -> level s blocks] for s = 1 .. L-1
    decoder: [unpool (coarse + skip) -> level s blocks] for s = L-2 .. 0

A block is pre-norm, as PTv3's: ``x += CPE(x)``, ``x += Attention(LN(x))``, ``x += MLP(LN(x))``.

- **CPE** (conditional positional encoding) is a submanifold 3x3x3 convolution over grid cells
  without a sparse-conv library: cell means of the features are gathered along the neighbour map of
  :mod:`mjx_iad.model.grid` (sorted keys + searchsorted) and multiplied by per-offset weights, then
  Dense + LN as in PTv3. ``cpe="sparse_conv"`` (the default) is the full convolution (27 C^2
  weights, PTv3's), ``cpe="depthwise"`` a depthwise one (27 C) whose following Dense mixes channels.
  Both gather the same (B, M, 27, C) neighbourhood; on the small preset (CPU, 64 two-link-cabinet
  states x 8 actions, 400 Adam steps) they fit the training set alike at equal parameter counts, but
  the full convolution generalised better to held-out states (mask IoU 0.92 vs 0.86, loss 1.28 vs 1.82).
- **Attention** runs in patches of ``patch_size`` consecutive points along a serialization order
  (:mod:`mjx_iad.model.serialization`); block i of a level uses order i mod len(orders). When
  training with ``shuffle_orders``, the orders of each level are permuted per forward pass (a
  ``"shuffle"`` rng); at eval the configured order is used. ``jax.nn.dot_product_attention`` with the
  configured implementation; None picks cuDNN's flash attention on a GPU in bf16, XLA elsewhere.
- **Pooling** merges runs of ``pooling_stride`` consecutive z-ordered points (Dense, max over the run,
  LN, GELU; coordinates averaged); **unpooling** adds the coarse features of each point's run to its
  projected skip features (PTv3's SerializedUnpooling). Static shapes throughout, no host sync.

LayerNorm replaces PTv3's BatchNorm (no batch statistics to carry). Parameters are float32; compute
runs in ``config.dtype``; F is returned in float32.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from converters.errors import InputError
from mjx_iad.model import gathers, grid, serialization
from mjx_iad.model.config import BackboneConfig


def compute_dtype(name: str):
    return jnp.bfloat16 if name == "bfloat16" else jnp.float32


def attention_implementation(requested: str | None, dtype: str, head_dim: int) -> str:
    """The configured implementation, or for None the fastest that runs here: cuDNN's fused (flash)
    attention on a GPU in bfloat16 with head sizes it supports, XLA otherwise (CPU, float32). So one
    configuration trains with cuDNN on the GPU and still runs on a CPU-only machine."""
    if requested is not None:
        return requested
    if jax.default_backend() == "gpu" and dtype == "bfloat16" and head_dim % 8 == 0 and head_dim <= 128:
        return "cudnn"
    return "xla"


def gather_points(x: jax.Array, index: jax.Array) -> jax.Array:
    """(B, M, C) and (B, ...) int indices into M -> (B, ..., C)."""
    return jax.vmap(lambda values, i: values[i])(x, index)


def permute_points(x: jax.Array, order: jax.Array, inverse: jax.Array, gradients: str) -> jax.Array:
    """(B, M, C) -> x[order] per cloud; with "gather" gradients the backward pass gathers by ``inverse``."""
    if gradients == "scatter":
        return gather_points(x, order)
    return jax.vmap(gathers.permute)(x, order, inverse)


@struct.dataclass
class Level:
    """Geometry of one U-Net level for a batch (integers only; no gradient flows through it)."""

    xyz: jax.Array  # (B, M, 3) centred points, metres
    order: jax.Array  # (B, O, M) int32 serialization orders
    inverse: jax.Array  # (B, O, M) int32 their inverses
    cells: grid.Neighbourhood  # batched: cell (B, M), count (B, M), neighbours / valid (B, M, 27)
    pooling: grid.Pooling | None  # into the next level; None at the coarsest


def build_levels(xyz: jax.Array, config: BackboneConfig) -> list[Level]:
    """(B, N, 3) centred points -> the geometry of every level (serialization, cells, pooling)."""
    depth = config.serialization_depth
    levels = []
    for s in range(config.num_stages):
        size = config.grid_size * 2**s
        cells_xyz = jax.vmap(lambda p, size=size: serialization.grid_coordinates(p, size, depth))(xyz)
        _, order, inverse = jax.vmap(lambda g: serialization.serialize_grid(g, config.orders, depth))(
            cells_xyz
        )
        cells = jax.vmap(lambda g: grid.neighbourhood(g, depth))(cells_xyz)
        pooling = None
        if s < config.num_stages - 1:
            pooling = jax.vmap(lambda p, size=size: grid.pooling_runs(p, size, config.pooling_stride, depth))(
                xyz
            )
        levels.append(Level(xyz=xyz, order=order, inverse=inverse, cells=cells, pooling=pooling))
        if pooling is not None:
            xyz = pooling.xyz
    return levels


def check_points(config: BackboneConfig, num_points: int) -> None:
    """Raise InputError unless N points fit the pooling and the attention patches of every level."""
    multiple = config.points_multiple
    if num_points % multiple:
        raise InputError(
            None,
            "xyz",
            f"N = {num_points} points is not a multiple of {multiple} (pooling_stride**(levels - 1))",
            f"use N = {num_points // multiple * multiple or multiple}",
        )
    for s in range(config.num_stages):
        m = num_points // config.pooling_stride**s
        if m > config.patch_size and m % config.patch_size:
            raise InputError(
                None,
                "xyz",
                f"level {s} holds {m} points, not a multiple of patch_size {config.patch_size}",
                "choose N and patch_size so that every level divides into patches",
            )


class Cpe(nn.Module):
    """Conditional positional encoding: a submanifold 3x3x3 convolution over grid cells, Dense, LN."""

    channels: int
    kind: str = "sparse_conv"
    dtype: str = "float32"
    gradients: str = "gather"

    @nn.compact
    def __call__(self, x: jax.Array, cells: grid.Neighbourhood) -> jax.Array:
        dtype = compute_dtype(self.dtype)
        offsets = grid.STENCIL.shape[0]
        mean = jax.vmap(grid.cell_mean)(x, cells)  # (B, M, C) per cell id
        if self.gradients == "scatter":  # per point, autodiff's transposes (the reference)
            around = gather_points(mean, cells.neighbours) * cells.valid[..., None].astype(dtype)
        else:  # per cell id, broadcast to the points after the convolution
            around = jax.vmap(gathers.stencil_gather)(mean, cells.cell_neighbours, cells.cell_valid)
        # around: (B, M, 27, C), per point ("scatter") or per cell id ("gather")
        if self.kind == "sparse_conv":
            init = nn.initializers.variance_scaling(
                1.0, "fan_in", "truncated_normal", in_axis=(0, 1), out_axis=2
            )
            kernel = self.param("kernel", init, (offsets, self.channels, self.channels), jnp.float32)
            y = jnp.einsum("bmkc,kcd->bmd", around, kernel.astype(dtype))
        else:
            init = nn.initializers.variance_scaling(1.0, "fan_in", "truncated_normal", in_axis=0, out_axis=1)
            kernel = self.param("kernel", init, (offsets, self.channels), jnp.float32)
            y = jnp.einsum("bmkc,kc->bmc", around, kernel.astype(dtype))
        if self.gradients != "scatter":
            y = gather_points(y, cells.cell)  # (B, M, C) per point
        y = y + self.param("bias", nn.initializers.zeros, (self.channels,), jnp.float32).astype(dtype)
        y = nn.Dense(self.channels, dtype=dtype, name="linear")(y)
        return nn.LayerNorm(dtype=dtype, name="norm")(y)


class PatchAttention(nn.Module):
    """Multi-head self-attention within patches of consecutive points along one serialization order."""

    channels: int
    heads: int
    patch_size: int
    dtype: str = "float32"
    implementation: str | None = None
    gradients: str = "gather"

    @nn.compact
    def __call__(self, x: jax.Array, order: jax.Array, inverse: jax.Array) -> jax.Array:
        b, m, c = x.shape
        dtype = compute_dtype(self.dtype)
        patch = min(self.patch_size, m)
        serialized = permute_points(x, order, inverse, self.gradients)
        qkv = nn.Dense(3 * c, dtype=dtype, name="qkv")(serialized)  # (B, M, 3C)
        qkv = qkv.reshape(b * (m // patch), patch, 3, self.heads, c // self.heads)
        implementation = attention_implementation(self.implementation, self.dtype, c // self.heads)
        out = jax.nn.dot_product_attention(
            qkv[:, :, 0], qkv[:, :, 1], qkv[:, :, 2], implementation=implementation
        )  # (B M/P, P, H, C/H)
        out = nn.Dense(c, dtype=dtype, name="proj")(out.reshape(b, m, c))
        return permute_points(out, inverse, order, self.gradients)  # back to the input order


class Block(nn.Module):
    channels: int
    heads: int
    config: BackboneConfig

    @nn.compact
    def __call__(self, x, cells: grid.Neighbourhood, order: jax.Array, inverse: jax.Array) -> jax.Array:
        cfg = self.config
        dtype = compute_dtype(cfg.dtype)
        x = x + Cpe(self.channels, cfg.cpe, cfg.dtype, cfg.gradients, name="cpe")(x, cells)
        h = nn.LayerNorm(dtype=dtype, name="norm1")(x)
        x = x + PatchAttention(
            self.channels, self.heads, cfg.patch_size, cfg.dtype, cfg.attention, cfg.gradients, name="attn"
        )(h, order, inverse)
        h = nn.LayerNorm(dtype=dtype, name="norm2")(x)
        h = nn.Dense(int(self.channels * cfg.mlp_ratio), dtype=dtype, name="fc1")(h)
        h = nn.Dense(self.channels, dtype=dtype, name="fc2")(nn.gelu(h))
        return x + h


class Pool(nn.Module):
    """Dense, max over each run of ``stride`` z-ordered points, LN, GELU: (B, M, C) -> (B, M/stride, C')."""

    channels: int
    stride: int
    dtype: str = "float32"
    gradients: str = "gather"

    @nn.compact
    def __call__(self, x: jax.Array, pooling: grid.Pooling) -> jax.Array:
        dtype = compute_dtype(self.dtype)
        b, m, _ = x.shape
        h = nn.Dense(self.channels, dtype=dtype, name="proj")(x)
        h = permute_points(h, pooling.order, pooling.inverse, self.gradients)  # (B, M, C') along the curve
        h = h.reshape(b, m // self.stride, self.stride, self.channels).max(axis=2)
        return nn.gelu(nn.LayerNorm(dtype=dtype, name="norm")(h))


class Unpool(nn.Module):
    """Coarse features broadcast back to their run's points plus the projected skip features."""

    channels: int
    dtype: str = "float32"
    gradients: str = "gather"

    @nn.compact
    def __call__(self, coarse: jax.Array, skip: jax.Array, pooling: grid.Pooling) -> jax.Array:
        dtype = compute_dtype(self.dtype)
        up = nn.gelu(
            nn.LayerNorm(dtype=dtype, name="norm")(nn.Dense(self.channels, dtype=dtype, name="proj")(coarse))
        )
        side = nn.gelu(
            nn.LayerNorm(dtype=dtype, name="skip_norm")(
                nn.Dense(self.channels, dtype=dtype, name="skip_proj")(skip)
            )
        )
        if self.gradients == "scatter":
            return side + gather_points(up, pooling.parent)
        return side + jax.vmap(gathers.run_broadcast)(up, pooling.order, pooling.parent)


class PointTransformer(nn.Module):
    """PTv3-style backbone: ``(xyz (B, N, 3) camera frame metres, features (B, N, 6)) -> F (B, N, d)``."""

    config: BackboneConfig = BackboneConfig()

    def _orders(self, level: Level, key: jax.Array | None) -> tuple[jax.Array, jax.Array]:
        """The level's orders, permuted along the order axis when a shuffle key is given."""
        if key is None:
            return level.order, level.inverse
        perm = jax.random.permutation(key, level.order.shape[1])
        return level.order[:, perm], level.inverse[:, perm]

    @nn.compact
    def __call__(self, xyz: jax.Array, features: jax.Array, train: bool = False) -> jax.Array:
        cfg = self.config
        dtype = compute_dtype(cfg.dtype)
        if xyz.ndim != 3 or xyz.shape[-1] != 3 or features.shape != xyz.shape[:2] + (cfg.in_channels,):
            raise InputError(
                None,
                "xyz / features",
                f"shapes {xyz.shape} / {features.shape} are not (B, N, 3) / (B, N, {cfg.in_channels})",
                "pass batched clouds",
            )
        check_points(cfg, xyz.shape[1])
        centred = xyz - jnp.mean(xyz, axis=1, keepdims=True)  # (B, N, 3)
        levels = jax.lax.stop_gradient(build_levels(centred, cfg))
        keys = [None] * cfg.num_stages
        if train and cfg.shuffle_orders:
            keys = list(jax.random.split(self.make_rng("shuffle"), cfg.num_stages))
        orders = [self._orders(level, key) for level, key in zip(levels, keys, strict=True)]

        x = jnp.concatenate([features, centred], axis=-1).astype(dtype)  # (B, N, 9)
        x = nn.gelu(
            nn.LayerNorm(dtype=dtype, name="stem_norm")(
                nn.Dense(cfg.stem_channels, dtype=dtype, name="stem")(x)
            )
        )

        def stage(x, s: int, channels: int, heads: int, depth: int, name: str) -> jax.Array:
            order, inverse = orders[s]
            count = order.shape[1]
            for i in range(depth):
                x = Block(channels, heads, cfg, name=f"{name}_block{i}")(
                    x, levels[s].cells, order[:, i % count], inverse[:, i % count]
                )
            return x

        skips = []
        for s in range(cfg.num_stages):
            channels = cfg.encoder_channels[s]
            if s > 0:
                x = Pool(channels, cfg.pooling_stride, cfg.dtype, cfg.gradients, name=f"pool{s}")(
                    x, levels[s - 1].pooling
                )
            elif cfg.stem_channels != channels:
                x = nn.Dense(channels, dtype=dtype, name="stem_out")(x)
            x = stage(x, s, channels, cfg.encoder_heads[s], cfg.encoder_depths[s], f"enc{s}")
            skips.append(x)
        for s in reversed(range(cfg.num_stages - 1)):
            channels = cfg.decoder_channels[s]
            x = Unpool(channels, cfg.dtype, cfg.gradients, name=f"unpool{s}")(x, skips[s], levels[s].pooling)
            x = stage(x, s, channels, cfg.decoder_heads[s], cfg.decoder_depths[s], f"dec{s}")
        return x.astype(jnp.float32)
