"""Configuration of the motion prior network: frozen dataclasses with working defaults and a JSON round trip.

``MotionPriorConfig.small()`` is the CPU / test preset, ``MotionPriorConfig.base()`` the GPU preset. A
checkpoint stores ``MotionPriorConfig.to_dict()`` as JSON beside the parameters, so evaluation rebuilds
the network with ``MotionPriorConfig.from_dict(json.load(f))``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from converters.errors import InputError

ORDERS = ("z", "z-trans", "hilbert", "hilbert-trans")
CPE_KINDS = ("sparse_conv", "depthwise")
DTYPES = ("float32", "bfloat16")
ATTENTION_IMPLEMENTATIONS = (None, "xla", "cudnn")
GRADIENT_KINDS = ("gather", "scatter")
MOTION_HEADS = ("direct", "joint", "projected")
MASK_HEADS = ("split", "relational")
MAX_SERIALIZATION_DEPTH = 10  # 3 x 10 bits: codes and cell keys fit 30 bits (uint32 / int32)


def _fail(element: str, message: str, hint: str) -> None:
    raise InputError(None, element, message, hint)


@dataclass(frozen=True)
class BackboneConfig:
    """The PTv3-style point transformer (:mod:`mjx_iad.model.backbone`).

    Level s of the U-Net holds ``N / pooling_stride**s`` points and uses grid cells of
    ``grid_size * 2**s`` metres (a surface cloud is about two-dimensional, so doubling the cell edge
    merges about 4 points: ``pooling_stride`` 4 keeps one pooled point per coarse cell on average).
    """

    grid_size: float = 0.02  # metres: cell edge at the finest level (CPE neighbourhood, serialization)
    serialization_depth: int = (
        10  # bits per axis; the serialized cube is 2**depth cells around the cloud's mean
    )
    in_channels: int = 6  # per-point input features (RGB + normal); centred xyz is appended inside
    stem_channels: int = 32
    encoder_channels: tuple[int, ...] = (32, 64, 96, 128)
    encoder_depths: tuple[int, ...] = (2, 2, 2, 2)
    encoder_heads: tuple[int, ...] = (2, 4, 6, 8)  # 16 channels a head
    decoder_channels: tuple[int, ...] = (64, 64, 96)  # level 0 .. L-2; F has decoder_channels[0] dims
    decoder_depths: tuple[int, ...] = (1, 1, 1)
    decoder_heads: tuple[int, ...] = (4, 4, 6)
    patch_size: int = 128  # points per attention patch (min(patch_size, points at the level))
    mlp_ratio: float = 4.0
    pooling_stride: int = 4  # consecutive z-ordered points merged into one coarse point
    orders: tuple[str, ...] = ORDERS  # block i of a stage attends along orders[i % len(orders)]
    shuffle_orders: bool = True  # permute the orders per forward pass when training (rngs={"shuffle": key})
    cpe: str = (
        "sparse_conv"  # "sparse_conv" (27 C^2 weights, PTv3's) | "depthwise" (27 C, then the C^2 Dense)
    )
    dtype: str = "float32"  # compute dtype; parameters are always float32
    attention: str | None = None  # "xla" | "cudnn" | None: cuDNN on a GPU in bf16, XLA elsewhere
    # Gradients of the index maps (orders, cells, the CPE's neighbour map, pooling runs): "gather" uses
    # their structure so backward passes are gathers (mjx_iad.model.gathers); "scatter" is autodiff's
    # scatter-add transposes, the reference. Same values and parameters either way.
    gradients: str = "gather"

    def __post_init__(self):
        stages = len(self.encoder_channels)
        if stages < 1:
            _fail("BackboneConfig.encoder_channels", "needs at least one stage", "give e.g. (32, 64, 128)")
        for name in ("encoder_depths", "encoder_heads"):
            if len(getattr(self, name)) != stages:
                _fail(
                    f"BackboneConfig.{name}",
                    f"has {len(getattr(self, name))} entries, expected {stages}",
                    "give one entry per encoder stage",
                )
        for name in ("decoder_channels", "decoder_depths", "decoder_heads"):
            if len(getattr(self, name)) != stages - 1:
                _fail(
                    f"BackboneConfig.{name}",
                    f"has {len(getattr(self, name))} entries, expected {stages - 1}",
                    "give one entry per encoder stage but the coarsest",
                )
        for prefix in ("encoder", "decoder"):
            for c, h in zip(
                getattr(self, f"{prefix}_channels"), getattr(self, f"{prefix}_heads"), strict=True
            ):
                if c % h:
                    _fail(
                        f"BackboneConfig.{prefix}_heads",
                        f"{c} channels are not divisible by {h} heads",
                        "choose heads that divide the channels",
                    )
        if not self.orders or any(o not in ORDERS for o in self.orders):
            _fail(
                "BackboneConfig.orders",
                f"{self.orders!r} is not a non-empty subset of {ORDERS}",
                "use names from " + ", ".join(ORDERS),
            )
        if self.cpe not in CPE_KINDS:
            _fail("BackboneConfig.cpe", f"unknown kind {self.cpe!r}", "use one of " + ", ".join(CPE_KINDS))
        if self.gradients not in GRADIENT_KINDS:
            _fail(
                "BackboneConfig.gradients",
                f"unknown kind {self.gradients!r}",
                "use one of " + ", ".join(GRADIENT_KINDS),
            )
        if self.dtype not in DTYPES:
            _fail("BackboneConfig.dtype", f"unknown dtype {self.dtype!r}", "use 'float32' or 'bfloat16'")
        if self.attention not in ATTENTION_IMPLEMENTATIONS:
            _fail(
                "BackboneConfig.attention",
                f"unknown implementation {self.attention!r}",
                "use null, 'xla' or 'cudnn'",
            )
        if self.attention == "cudnn" and self.dtype != "bfloat16":
            _fail(
                "BackboneConfig.attention",
                "cuDNN attention needs half-precision inputs",
                "set dtype to 'bfloat16' or attention to null / 'xla'",
            )
        if not 1 <= self.serialization_depth <= MAX_SERIALIZATION_DEPTH:
            _fail(
                "BackboneConfig.serialization_depth",
                f"{self.serialization_depth} is outside [1, 10]",
                "10 bits per axis fit 30-bit codes",
            )
        if not self.grid_size > 0 or self.patch_size < 1 or self.pooling_stride < 2 or not self.mlp_ratio > 0:
            _fail(
                "BackboneConfig",
                "grid_size, patch_size, pooling_stride or mlp_ratio is out of range",
                "grid_size > 0, patch_size >= 1, pooling_stride >= 2, mlp_ratio > 0",
            )

    @property
    def num_stages(self) -> int:
        return len(self.encoder_channels)

    @property
    def out_channels(self) -> int:
        """d, the per-point feature size F the backbone returns."""
        return self.decoder_channels[0] if self.decoder_channels else self.encoder_channels[0]

    @property
    def points_multiple(self) -> int:
        """N must be a multiple of this (every pooling merges ``pooling_stride`` points)."""
        return self.pooling_stride ** (self.num_stages - 1)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BackboneConfig:
        return cls(**_fields(cls, d))


@dataclass(frozen=True)
class HeadConfig:
    """Hidden layer sizes of the motion head and the segmentation (mask) head (:mod:`mjx_iad.model.heads`)."""

    motion_hidden: tuple[int, ...] = (128, 128)  # concat(F_p, u) -> ... -> 11 values
    mask_hidden: tuple[int, ...] = (64, 64)  # concat(F, F_p) -> ... -> 1 logit; the first layer is split
    confidence_init: float = 2.0  # initial confidence logit (sigmoid 0.88) so early motion losses count
    # "direct": the head regresses the motion (6D rotation + t_L, the paper's form); "joint": it
    # predicts the joint of p's part and the motion follows from the action (heads.joint_motion);
    # "projected": the direct head's outputs built on directions predicted at p, read against u
    # (heads.ProjectedMotionHead).
    motion: str = "direct"
    # "split": concat(F_i, F_p) -> MLP (the first layer split per state / per action); "relational":
    # the same plus a learned similarity of F_i and F_p and the offset x_i - p (heads.MaskHead)
    mask: str = "split"
    action_distance: float = (
        0.18  # metres: the action's length d the joint head moves p by (SuctionConfig.distance)
    )
    # A success head (heads.SuccessHead): concat(F_p, u) -> MLP -> the logit that the action moves p
    # (the engine's success: more than 1 cm), Where2Act's actionability beside the motion. Off in
    # the paper's prior; the AD loop can drop candidates it holds unlikely (AnticipationConfig.min_success).
    success: bool = False
    success_hidden: tuple[int, ...] = (64,)

    def __post_init__(self):
        if self.motion not in MOTION_HEADS:
            _fail(
                "HeadConfig.motion", f"unknown head {self.motion!r}", "use one of " + ", ".join(MOTION_HEADS)
            )
        if self.mask not in MASK_HEADS:
            _fail("HeadConfig.mask", f"unknown head {self.mask!r}", "use one of " + ", ".join(MASK_HEADS))
        if not self.action_distance > 0:
            _fail(
                "HeadConfig.action_distance",
                f"{self.action_distance} is not positive",
                "give the action's length in metres",
            )
        if not self.mask_hidden or any(
            h < 1 for h in self.mask_hidden + self.motion_hidden + self.success_hidden
        ):
            _fail(
                "HeadConfig.mask_hidden",
                "needs at least one positive layer size (the split layer)",
                "give e.g. (64, 64)",
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> HeadConfig:
        return cls(**_fields(cls, d))


@dataclass(frozen=True)
class MotionPriorConfig:
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    heads: HeadConfig = field(default_factory=HeadConfig)

    def to_dict(self) -> dict[str, Any]:
        return {"backbone": self.backbone.to_dict(), "heads": self.heads.to_dict()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MotionPriorConfig:
        d = _fields(cls, d)
        return cls(
            backbone=BackboneConfig.from_dict(d.get("backbone", {})),
            heads=HeadConfig.from_dict(d.get("heads", {})),
        )

    @classmethod
    def small(cls) -> MotionPriorConfig:
        """CPU / test preset: 0.48M parameters; clouds of a few hundred points (N % 16 == 0)."""
        return cls(
            backbone=BackboneConfig(
                grid_size=0.05,
                stem_channels=16,
                encoder_channels=(16, 32, 64),
                encoder_depths=(1, 1, 2),
                encoder_heads=(1, 2, 4),
                decoder_channels=(32, 32),
                decoder_depths=(1, 1),
                decoder_heads=(2, 2),
                patch_size=64,
            ),
            heads=HeadConfig(motion_hidden=(64, 64), mask_hidden=(32, 32)),
        )

    @classmethod
    def tiny(cls) -> MotionPriorConfig:
        """Plumbing preset (N % 4 == 0): two stages of one block, heads of one layer. It learns little;
        it is for tests of what wraps the network (training loop, resume, sharding, export), where
        the small network's compile time dominates on 2 CPU cores."""
        return cls(
            backbone=BackboneConfig(
                grid_size=0.05,
                stem_channels=16,
                encoder_channels=(16, 32),
                encoder_depths=(1, 1),
                encoder_heads=(1, 2),
                decoder_channels=(16,),
                decoder_depths=(1,),
                decoder_heads=(1,),
                patch_size=64,
            ),
            heads=HeadConfig(motion_hidden=(32,), mask_hidden=(16,)),
        )

    @classmethod
    def base(cls) -> MotionPriorConfig:
        """GPU preset for N = 4096 (N % 64 == 0): the default network in bf16 compute, 3.27M parameters
        (12.5 MiB in float32), the scale of the measured 2.66M-parameter PTv3-lite probe."""
        return cls(backbone=BackboneConfig(dtype="bfloat16"), heads=HeadConfig())


def _fields(cls, d: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments for ``cls`` from a JSON dict: unknown keys are refused, lists become tuples."""
    if not isinstance(d, dict):
        _fail(cls.__name__, f"expected a JSON object, got {type(d).__name__}", "pass the dict from to_dict()")
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(known))
    if unknown:
        _fail(cls.__name__, f"unknown keys {unknown}", "remove them or use keys from " + ", ".join(known))
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
