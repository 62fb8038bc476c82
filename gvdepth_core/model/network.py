"""The GVDepth network: encoder, ground-embedded decoder, one small UNet per cue, and the fusion.

One class serves every representation the paper compares, so the ablations run the same code:

========== =====================================================================================
baseline   direct metric depth regression
focal      D = D_F, the focal canonical transform (Metric3D-style)
vertical   D = D_Y, the vertical canonical transform (the paper's)
fusion     D = (Σ_Y·D_F + Σ_F·D_Y) / (Σ_Y + Σ_F), both cues with their uncertainties (GVDepth)
gedepth    D = A·D_G + (1 - A)·D_R, ground depth blended with residual depth by a sigmoid A (GEDepth)
========== =====================================================================================

The network input is RGB in [0, 1], [B, 3, H, W], any H and W (padded to the encoder stride inside),
and a camera tensor [B, 6] (see :mod:`gvdepth_core.geometry.formulas`). Σ is an L1 error scale in metres; the
heads predict it relative to the depth (Σ = D·exp(s)), so it follows the depth's scale.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..geometry import formulas as geometry
from ..config import from_section
from ..inference.resolution import ResolutionBand
from .encoders import build_encoder

REPRESENTATIONS = ("baseline", "focal", "vertical", "fusion", "gedepth")
VERTICAL_ROWS = ("relative", "fraction", "absolute")

#: Decoder (strides 16-2) and cue-UNet (strides 2-16) widths by name: v1's CPU default, and the bundled model's
#: (wider at strides 16-4, where objects are resolved; stride 2 unchanged). The paper's GPU decoder: 756/512/256/128.
WIDTHS = {"default": {"decoder_channels": (64, 48, 32, 16), "unet_channels": (16, 16, 16, 32)},
          "wide": {"decoder_channels": (128, 96, 48, 16), "unet_channels": (16, 32, 64, 128)}}

#: Output maps, in the order ONNX graphs return them.
OUTPUT_NAMES = ("depth", "depth_focal", "depth_vertical", "sigma_focal", "sigma_vertical",
                "canonical_focal", "canonical_vertical")

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)
# Direct depth and C_F heads regress log-depth around this many metres (canonical metres for C_F).
_DEPTH_PRIOR_M = 20.0
_LOG_SIGMA_RANGE = (-7.0, 2.0)
# Δ = softplus(k·y)/k: the head moves Δ k times faster than softplus(y) would (Adam moves each weight by about
# the learning rate per step, so a bias at -6 took ~1000 steps to move 0.1 with k = 1), while y < -0.3 is still
# ground to within 1e-4 in h/d.
_RELATIVE_ROW_SHARPNESS = 20.0
_RELATIVE_ROW_INIT = -0.3
# The fraction C_Y starts 2% of the way from each pixel's own row to the near bound (where the 250-step recipe probes started it).
_FRACTION_ROW_INIT = 0.02
#: A relative C_Y offset below this fraction of the pixel's own h/d (the contact is within ~3% of the depth of the
#: ground seen at its own row) says "this pixel is ground": its vertical depth is then exactly the analytic one.
GROUND_FRACTION = 0.03
#: The ground head's probability at or above which a pixel takes the analytic ground depth (a false "ground" on an
#: obstacle costs more than a missed ground pixel, which keeps the fused depth).
GROUND_HEAD_THRESHOLD = 0.9
#: ... and where the fused depth is already within this (relative) of the analytic ground depth: the head knows
#: what looks like ground, not whether it lies on the h/θ plane (a rail embankment 0.5 m above the road looks like
#: ground, and its plane depth is 40% too far). At 0.2 it snapped 14% of kitti_depth_gt's obstacle pixels, at 0.1
#: 3% (docs/results/history/ground_head.md)
GROUND_HEAD_AGREEMENT = 0.1
#: The ground head's bias at start (p = 0.018): a head added to a trained model changes nothing until it has learnt.
_GROUND_HEAD_INIT_BIAS = -4.0


@dataclass
class ModelConfig:
    representation: str = "fusion"
    backbone: str = "tf_efficientnet_lite0"
    #: None (random), "imagenet" (bundled Lite0 weights) or a local checkpoint path. Only used when a model is
    #: built from scratch; a GVDepth checkpoint carries all weights itself.
    encoder_weights: str | None = "imagenet"
    tiny_width: int = 8
    #: Decoder widths at strides 16, 8, 4, 2 (:data:`WIDTHS`).
    decoder_channels: tuple[int, ...] = WIDTHS["default"]["decoder_channels"]
    #: Per-cue UNet widths at strides 2, 4, 8, 16.
    unet_channels: tuple[int, ...] = WIDTHS["default"]["unet_channels"]
    ground_embedding: bool = True
    #: The focal length (px) at which C_F is metric. Kept near the focal lengths the network sees at its
    #: inference resolutions (~100-400 px), so that D_F starts at the 20 m prior as the other heads do: at
    #: 1000 px it started ~5x too near, a log-offset the head bias needs thousands of AdamW steps to cross.
    focal_canonical: float = 200.0
    #: The far bound of C_Y: d_max at the reference height. Bounds are kept in camera heights so that D_Y
    #: scales exactly with h; at height h the far bound is max_depth_m * h / reference_height_m.
    max_depth_m: float = 80.0
    near_depth_m: float = 1.0
    reference_height_m: float = 1.65
    #: How the vertical head parameterises C_Y. ``relative`` (the default): a non-negative offset below the
    #: pixel's own row, in normalised rows (Δ = (v_G - v) cos θ / f_y, the change in h/d), so a pixel the
    #: network takes for ground is its own contact point and gets the analytic ground depth on any camera.
    #: ``fraction``: a sigmoid fraction of the way from the pixel's own row to the near bound,
    #: ``v_G = v + (v_near - v)·σ(y)`` (h/d is affine in the row, so it is that fraction of the h/d left below),
    #: which moves an obstacle pixel's contact in proportion to the room below it, far in a few steps.
    #: ``absolute``: a sigmoid between the far and near ground rows (checkpoints before the field existed).
    vertical_row: str = "relative"
    #: A ground head (fusion only): a small classifier of ground pixels (:class:`GroundHead`); where it is
    #: confident (:data:`GROUND_HEAD_THRESHOLD`) the fused depth is the analytic ground depth of h and θ, exact where
    #: the road is the plane, whatever the σ heads prefer (they learn the errors of the frames the network fits,
    #: and on frames it never saw they trust the focal cue on the ground: docs/results/history/finish_probes.md).
    ground_head: bool = False

    def __post_init__(self) -> None:
        self.decoder_channels = tuple(int(c) for c in self.decoder_channels)
        self.unet_channels = tuple(int(c) for c in self.unet_channels)
        if self.representation not in REPRESENTATIONS:
            raise ValueError(f"representation must be one of {REPRESENTATIONS}, got {self.representation!r}")
        if len(self.decoder_channels) != 4:
            raise ValueError(f"decoder_channels needs 4 widths (strides 16, 8, 4, 2), got {self.decoder_channels}")
        if len(self.unet_channels) != 4:
            raise ValueError(f"unet_channels needs 4 widths (strides 2, 4, 8, 16), got {self.unet_channels}")
        if self.vertical_row not in VERTICAL_ROWS:
            raise ValueError(f"vertical_row must be one of {VERTICAL_ROWS}, got {self.vertical_row!r}")
        if not 0 < self.near_depth_m < self.max_depth_m:
            raise ValueError("need 0 < near_depth_m < max_depth_m")

    @property
    def far_ratio(self) -> float:
        return self.max_depth_m / self.reference_height_m

    @property
    def near_ratio(self) -> float:
        return self.near_depth_m / self.reference_height_m

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["decoder_channels"] = list(self.decoder_channels)
        d["unet_channels"] = list(self.unet_channels)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ModelConfig":
        return from_section(cls, data, "model config")


def conv_bn_relu(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def conv1x1_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class Decoder(nn.Module):
    """Stride 32 -> 2 with skip connections; the ground embedding joins every stage.

    Each stage maps [skip, embedding] through a 1x1 lateral conv to the stage's width, then a 3x3 conv mixes
    it with the upsampled coarser stage. Keeping every 3x3 conv's channels at the configured widths (multiples
    of 16 by default) lets onnxruntime run them in its blocked NCHWc layout, about 2x faster on AVX-512 than
    odd channel counts such as 16 + 2 embedding channels.
    """

    def __init__(self, encoder_channels: list[int], widths: tuple[int, ...], embed_channels: int):
        super().__init__()
        skips = encoder_channels[-2::-1]  # strides 16, 8, 4, 2
        self.embed_channels = embed_channels
        self.laterals = nn.ModuleList(conv1x1_bn_relu(skip + embed_channels, width) for skip, width in zip(skips, widths))
        self.blocks = nn.ModuleList()
        cin = encoder_channels[-1]
        for width in widths:
            self.blocks.append(conv_bn_relu(cin + width, width))
            cin = width

    def forward(self, feats: list[Tensor], embeds: list[Tensor]) -> Tensor:
        x = feats[-1]
        for lateral, block, skip, embed in zip(self.laterals, self.blocks, feats[-2::-1], embeds):
            x = F.interpolate(x, scale_factor=2.0, mode="nearest")
            side = lateral(torch.cat([skip, embed], dim=1) if self.embed_channels else skip)
            x = block(torch.cat([x, side], dim=1))
        return x


class GroundHead(nn.Module):
    """Which pixels are ground: the encoder's stride-8 and stride-16 features (what the pixel looks like: road,
    car, wall; a head on the decoder's last 16 depth channels alone snapped 30% of kitti_depth_gt's obstacle pixels
    to the ground), reduced and brought beside the decoder's output (where it lies) averaged to stride 4, then a
    small conv head; logits at stride 4. At stride 2 its 3x3 conv over 48 channels cost 14% of the model's time, and
    whether a pixel is ground does not need the depth's resolution."""

    def __init__(self, encoder_channels: list[int], decoder_channels: int, width: int = 32):
        super().__init__()
        self.reduce = nn.ModuleList(nn.Conv2d(encoder_channels[i], 16, 1) for i in (2, 3))
        self.mix = nn.Sequential(nn.Conv2d(decoder_channels + 32, width, 3, 1, 1), nn.ReLU(inplace=True),
                                 nn.Conv2d(width, 1, 1))
        with torch.no_grad():
            self.mix[-1].bias.fill_(_GROUND_HEAD_INIT_BIAS)

    stride = 4

    def forward(self, x: Tensor, feats: list[Tensor]) -> Tensor:
        x = F.avg_pool2d(x, 2)
        size = x.shape[-2:]
        looks = [F.interpolate(reduce(feats[i]), size=size, mode="bilinear", align_corners=False)
                 for reduce, i in zip(self.reduce, (2, 3))]
        return self.mix(torch.cat([x, *looks], dim=1))


class CueUNet(nn.Module):
    """3 down / 3 up conv blocks at strides 2-16, then a 1x1 head with ``out_channels`` maps."""

    def __init__(self, cin: int, widths: tuple[int, ...], out_channels: int):
        super().__init__()
        self.inp = conv_bn_relu(cin, widths[0])
        self.down = nn.ModuleList(conv_bn_relu(a, b, stride=2) for a, b in zip(widths[:-1], widths[1:]))
        self.up = nn.ModuleList(conv_bn_relu(b + a, a) for a, b in zip(widths[-2::-1], widths[:0:-1]))
        self.head = nn.Conv2d(widths[0], out_channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        x = self.inp(x)
        skips = []
        for down in self.down:
            skips.append(x)
            x = down(x)
        for up, skip in zip(self.up, reversed(skips)):
            x = up(torch.cat([F.interpolate(x, scale_factor=2.0, mode="nearest"), skip], dim=1))
        return self.head(x)


class GVDepthModel(nn.Module):
    stride = 32

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        #: the heights it was trained on and is best run at (set when loaded or trained; None when just built)
        self.resolution: ResolutionBand | None = None
        #: the :class:`~gvdepth_core.inference.layout_prior.LayoutPrior` of its real training frames (set when loaded or trained)
        self.layout_prior = None
        #: the σ/D above which its card says not to trust its fused depth (the node's gates at -1 apply it; None:
        #: no recommendation, publish all). Set when loaded, or when bundled (bench/model_card.py --gate).
        self.recommended_gate: float | None = None
        kwargs = {"width": config.tiny_width} if config.backbone == "tiny" else {}
        self.encoder = build_encoder(config.backbone, config.encoder_weights, **kwargs)
        if list(self.encoder.reductions) != [2, 4, 8, 16, 32]:
            raise ValueError(f"encoder must give strides 2..32, {config.backbone} gives {self.encoder.reductions}")
        embed = 2 if config.ground_embedding else 0
        self.decoder = Decoder(list(self.encoder.channels), config.decoder_channels, embed)
        cue_in = config.decoder_channels[-1]  # the embedding reaches the cues through the decoder's last stage
        rep = config.representation
        self.focal_branch = CueUNet(cue_in, config.unet_channels, 2) if rep in ("baseline", "focal", "fusion") else None
        self.vertical_branch = CueUNet(cue_in, config.unet_channels, 2) if rep in ("vertical", "fusion") else None
        if self.vertical_branch is not None and config.vertical_row != "absolute":
            self.reset_vertical_row()
        elif self.vertical_branch is not None:
            # Start C_Y at the ground row of the depth prior, as the direct heads start at it: the sigmoid's
            # position between the far and near rows is affine in h/d, so this bias holds for every camera.
            prior = config.reference_height_m / _DEPTH_PRIOR_M
            fraction = (prior - 1 / config.far_ratio) / (1 / config.near_ratio - 1 / config.far_ratio)
            with torch.no_grad():
                self.vertical_branch.head.bias[0] = math.log(fraction / (1 - fraction))
        self.residual_branch = CueUNet(cue_in, config.unet_channels, 3) if rep == "gedepth" else None
        self.ground_head = None
        if config.ground_head:
            if rep != "fusion" or config.vertical_row != "relative":
                raise ValueError("ground_head needs the fusion representation with the relative vertical row")
            self.ground_head = GroundHead(list(self.encoder.channels), cue_in)
        self.register_buffer("mean", torch.tensor(_IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def reset_vertical_row(self) -> None:
        """Start every pixel near the ground: relative C_Y offset softplus(-6)/20 ≈ 1.2e-4 in h/d (the analytic
        ground depth below the far row and the far bound above it, from the first step on any camera), or the
        fraction C_Y's 2% of the way to the near bound. Also for the weights of a checkpoint with another C_Y
        parameterisation, whose row channel means something else."""
        init = _RELATIVE_ROW_INIT if self.config.vertical_row == "relative" else \
            math.log(_FRACTION_ROW_INIT / (1 - _FRACTION_ROW_INIT))
        with torch.no_grad():
            self.vertical_branch.head.weight[0].zero_()
            self.vertical_branch.head.bias[0] = init

    # ---------------------------------------------------------------------------------------------
    def forward(self, image: Tensor, camera: Tensor) -> dict[str, Tensor]:
        """image [B, 3, H, W] RGB in [0, 1]; camera [B, 6]. Returns :data:`OUTPUT_NAMES` maps [B, 1, H, W] (and, with
        a ground head, its logits as ``ground_logit``, for its loss; not an ONNX output)."""
        cfg = self.config
        height, width = image.shape[-2], image.shape[-1]
        pad_h = (self.stride - height % self.stride) % self.stride
        pad_w = (self.stride - width % self.stride) % self.stride
        # Padding right and bottom leaves the intrinsics (and C_Y, counted from the top) unchanged.
        x = F.pad((image - self.mean) / self.std, (0, pad_w, 0, pad_h), mode="replicate")
        feats = self.encoder(x)
        embeds = [geometry.ground_embedding(camera, f.shape[-2], f.shape[-1], s)
                  for f, s in zip(feats[-2::-1], (16.0, 8.0, 4.0, 2.0))] if cfg.ground_embedding else [None] * 4
        x = self.decoder(feats, embeds)

        # The heads run at stride 2; their raw outputs are upsampled to the input size before the transforms, so
        # that the geometry (the ground depth above all, nonlinear in the row) is exact at every output pixel.
        _, v = geometry.pixel_grid(height, width, like=x)
        nan = x.new_full((x.shape[0], 1, height, width), math.nan)
        on_ground = None
        out = dict.fromkeys(OUTPUT_NAMES, nan)
        if self.focal_branch is not None:
            y = _upsample(self.focal_branch(x), height, width)
            canonical = _DEPTH_PRIOR_M * torch.exp(y[:, :1].clamp(-6.0, 6.0))
            depth_f = canonical if cfg.representation == "baseline" else geometry.fct(canonical, camera, cfg.focal_canonical)
            out.update(depth_focal=depth_f, canonical_focal=canonical, sigma_focal=_sigma(depth_f, y[:, 1:2]))
        if self.vertical_branch is not None:
            y = _upsample(self.vertical_branch(x), height, width)
            if cfg.vertical_row != "absolute":
                own = geometry.own_ground_ratio(v, camera, cfg.far_ratio, cfg.near_ratio)
                if cfg.vertical_row == "relative":
                    offset = F.softplus((_RELATIVE_ROW_SHARPNESS * y[:, :1]).clamp(min=-30.0)) / _RELATIVE_ROW_SHARPNESS
                else:
                    offset = (1.0 / cfg.near_ratio - own) * torch.sigmoid(y[:, :1])
                on_ground = offset < GROUND_FRACTION * own
                # snapped to the pixel's own ground row where it calls it ground (far ground errs most: 0.003 in h/d
                # is 10% at 50 m), straight through: the offset keeps its gradient, so training still moves it
                offset = offset - (offset * on_ground).detach()
                row = geometry.row_below(own, offset, camera, cfg.near_ratio)
            else:
                v_far, v_near = geometry.vct_bounds(camera, cfg.far_ratio, cfg.near_ratio)
                row = v_far + (v_near - v_far) * torch.sigmoid(y[:, :1])
            depth_y = geometry.vct(row, v, camera)
            out.update(depth_vertical=depth_y, canonical_vertical=row, sigma_vertical=_sigma(depth_y, y[:, 1:2]))
        if self.residual_branch is not None:
            y = _upsample(self.residual_branch(x), height, width)
            depth_ground = geometry.bounded_ground_depth(v, camera, cfg.near_ratio, cfg.far_ratio)
            depth_residual = _DEPTH_PRIOR_M * torch.exp(y[:, :1].clamp(-6.0, 6.0))
            attention = torch.sigmoid(y[:, 2:3])
            out.update(depth=attention * depth_ground + (1 - attention) * depth_residual,
                       depth_focal=depth_residual, sigma_focal=_sigma(depth_residual, y[:, 1:2]),
                       depth_vertical=depth_ground)

        if cfg.representation == "fusion":
            out["depth"] = fuse(out["depth_focal"], out["sigma_focal"], out["depth_vertical"], out["sigma_vertical"],
                                on_ground)
        if self.ground_head is not None:
            logit = _upsample(self.ground_head(x, feats), height, width, float(self.ground_head.stride))
            below_far = geometry.inverse_ground_ratio(v, camera) > 1.0 / cfg.far_ratio  # the analytic depth is in range
            analytic = geometry.bounded_ground_depth(v, camera, cfg.near_ratio, cfg.far_ratio)
            agrees = (out["depth"] / analytic - 1.0).abs() <= GROUND_HEAD_AGREEMENT
            confident = (torch.sigmoid(logit) >= GROUND_HEAD_THRESHOLD) & below_far & agrees
            out["depth"] = torch.where(confident, analytic.expand_as(out["depth"]), out["depth"])
            return {**{name: out[name] for name in OUTPUT_NAMES}, "ground_logit": logit}
        elif cfg.representation in ("baseline", "focal"):
            out["depth"] = out["depth_focal"]
        elif cfg.representation == "vertical":
            out["depth"] = out["depth_vertical"]

        return {name: out[name] for name in OUTPUT_NAMES}


def fuse(depth_f: Tensor, sigma_f: Tensor, depth_y: Tensor, sigma_y: Tensor, on_ground: Tensor | None = None) -> Tensor:
    """The uncertainty-weighted fusion ``(Σ_Y·D_F + Σ_F·D_Y) / (Σ_F + Σ_Y)``, except where the vertical cue says
    the pixel is ground (``on_ground``) and is the more confident cue: there D_Y is the analytic ground depth,
    exact by construction, and any weight on D_F only moves the fused depth away from it."""
    fused = (sigma_y * depth_f + sigma_f * depth_y) / (sigma_f + sigma_y)
    if on_ground is None:
        return fused
    return torch.where(on_ground & (sigma_y <= sigma_f), depth_y, fused)


def _sigma(depth: Tensor, log_relative: Tensor) -> Tensor:
    return depth * torch.exp(log_relative.clamp(*_LOG_SIGMA_RANGE))


def _upsample(x: Tensor, height: int, width: int, factor: float = 2.0) -> Tensor:
    x = F.interpolate(x, scale_factor=factor, mode="bilinear", align_corners=False)
    return x[..., :height, :width]


class OnnxWrapper(nn.Module):
    """Returns the outputs as a tuple in :data:`OUTPUT_NAMES` order, as ONNX graphs need."""

    def __init__(self, model: GVDepthModel):
        super().__init__()
        self.model = model

    def forward(self, image: Tensor, camera: Tensor) -> tuple[Tensor, ...]:
        out = self.model(image, camera)
        return tuple(out[name] for name in OUTPUT_NAMES)


def build_model(config: ModelConfig | dict[str, Any] | None = None, **overrides: Any) -> GVDepthModel:
    if config is None:
        config = ModelConfig(**overrides)
    elif isinstance(config, dict):
        config = ModelConfig.from_dict({**config, **overrides})
    elif overrides:
        config = ModelConfig.from_dict({**config.to_dict(), **overrides})
    return GVDepthModel(config)
