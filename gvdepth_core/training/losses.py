"""Training losses: L = L_SIlog + 0.5 L_unc + 0.1 L_con (method.md, Training), plus an optional sky hinge and an
obstacle term: SIlog and uncertainty L1 again over the GT pixels that stand above the ground plane. Those are a
few percent of a LiDAR frame's pixels, so in the image-wide terms the ground outvotes them; the obstacle term
gives them a say of their own. And a ground term: on GT pixels that lie on the ground plane, the vertical cue's
relative offset from the pixel's own ground row, so the head learns to call the ground ground (its depth is then
snapped to the exact analytic one) instead of settling, under the σ-weighted L1, on a contact a few rows lower;
``ground_fused`` is the same offset of the fused depth, so that the fusion's weights (the two σ) learn which cue
to believe on the ground, not only each cue its own error; ``ground_sigma`` asks the same of the two σ directly,
``softplus(log σ_Y - log σ_F)`` on GT ground pixels: a LiDAR frame's road is not the plane, so the vertical cue,
pulled to the plane, keeps an error there that the focal cue memorises away on training frames, and their σ then
prefer the focal cue on the ground, where on frames never seen it errs about twice as much. ``obstacle_sigma``
is its mirror on the GT obstacle pixels, ``softplus(log σ_F - log σ_Y)``: there the focal cue is the one to
believe, and a σ_Y lowered on the ground must not spread to the feet of the obstacles standing on it.

Self-supervision from video (Monodepth2's terms, metric through the known ego-motion, :mod:`.warp`): the
photometric error ``0.85 (1 - SSIM) / 2 + 0.15 L1`` of each source frame warped into the target, its per-pixel
minimum over sources, auto-masking (pixels a source explains better unwarped: static scenes, objects moving with
the camera), and an edge-aware smoothness of the mean-normalised inverse depth. It reaches every pixel, above the
LiDAR's top row too."""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor


@dataclass(frozen=True)
class ViewSynthesisConfig:
    """The robust parts of the photometric loss, each a switch so that what it buys can be measured (Monodepth2's
    ablations): ``automask`` (drop pixels a source explains better unwarped), ``minimum`` (the per-pixel minimum over
    the sources; False: their mean over the sources that see the pixel) and ``ssim_weight`` (the SSIM share of the
    error; 0 for L1 alone). The metric of :mod:`gvdepth_core.evaluation.video_metrics` keeps the defaults whatever a run trains
    with."""

    automask: bool = True
    minimum: bool = True
    ssim_weight: float = 0.85

    def __post_init__(self) -> None:
        if not 0.0 <= self.ssim_weight <= 1.0:
            raise ValueError(f"view_synthesis.ssim_weight must be in [0, 1], got {self.ssim_weight}")


def silog_loss(pred: Tensor, gt: Tensor, mask: Tensor, alpha: float = 10.0, lam: float = 0.15) -> Tensor:
    """``alpha * sqrt(Var[E] + lam * Mean[E]^2)`` with ``E = log D - log D*`` over valid pixels (per batch)."""
    e = torch.log(pred.clamp_min(1e-3)[mask]) - torch.log(gt[mask])
    if e.numel() < 2:
        return pred.sum() * 0.0
    return alpha * torch.sqrt(e.var(unbiased=False) + lam * e.mean() ** 2 + 1e-8)


def uncertainty_l1_loss(outputs: dict[str, Tensor], gt: Tensor, mask: Tensor) -> Tensor:
    """``Σ_F⁻¹|D_F - D*| + Σ_Y⁻¹|D_Y - D*| + log Σ_F + log Σ_Y``, averaged over valid pixels.

    Cues a representation lacks (NaN maps) contribute nothing.
    """
    total = gt.new_zeros(())
    for cue in ("focal", "vertical"):
        depth, sigma = outputs[f"depth_{cue}"], outputs[f"sigma_{cue}"]
        ok = mask & torch.isfinite(depth) & torch.isfinite(sigma)
        if ok.any():
            s = sigma[ok].clamp_min(1e-4)
            total = total + (torch.abs(depth[ok] - gt[ok]) / s + torch.log(s)).mean()
    return total


def sky_loss(outputs: dict[str, Tensor], sky: Tensor, sky_depth_m: float) -> Tensor:
    """A hinge toward ``sky_depth_m`` (beyond the published range) on sky pixels: ``max(0, log d_sky - log D)``
    for the fused depth and each cue, averaged. Depth already beyond it costs nothing, so the sky is published
    as NaN and adds no points, whatever depth beyond the range the network settles on."""
    total, count = sky.new_zeros((), dtype=torch.float32), 0
    if not sky.any():
        return total
    target = torch.log(torch.tensor(float(sky_depth_m)))
    for name in ("depth", "depth_focal", "depth_vertical"):
        depth = outputs[name][sky]
        ok = torch.isfinite(depth)
        if ok.any():
            total = total + F.relu(target - torch.log(depth[ok].clamp_min(1e-3))).mean()
            count += 1
    return total / max(count, 1)


def ground_loss(depth: Tensor, ground_depth: Tensor, ground: Tensor) -> Tensor:
    """``|D_G / D - 1|`` over the GT ground pixels ``ground``, with ``D_G`` the analytic ground depth of each
    pixel's own row. For the vertical cue's ``D_Y``: its offset from its own contact row as a fraction of its own
    h/d (h/d is affine in the row), the quantity the network's ground snapping thresholds; for the fused depth,
    the same offset of what is published. The label is the plane, not the LiDAR depth, so the term does not learn
    the LiDAR's noise."""
    ok = ground & torch.isfinite(depth) & torch.isfinite(ground_depth)
    if not ok.any():
        return depth.nan_to_num(0.0).sum() * 0.0
    return torch.abs(ground_depth[ok] / depth[ok].clamp_min(1e-3) - 1.0).mean()


def cue_preference_loss(out: dict[str, Tensor], where: Tensor, preferred: str) -> Tensor:
    """``softplus(log σ_preferred - log σ_other)`` over the pixels ``where`` (``preferred``: "vertical" or "focal"):
    0.69 where the cues claim the same uncertainty, falling towards 0 as the preferred cue's σ drops below the
    other's."""
    other = {"vertical": "focal", "focal": "vertical"}[preferred]
    mine, theirs = out[f"sigma_{preferred}"], out[f"sigma_{other}"]
    ok = where & torch.isfinite(mine) & torch.isfinite(theirs)
    if not ok.any():
        return mine.nan_to_num(0.0).sum() * 0.0
    return F.softplus(torch.log(mine[ok].clamp_min(1e-6)) - torch.log(theirs[ok].clamp_min(1e-6))).mean()


def consistency_loss(depth_1: Tensor, depth_2: Tensor, grid_1_in_2: Tensor, valid: Tensor) -> Tensor:
    """``|T2 ∘ T1⁻¹ ∘ D_1 - sg(D_2)|`` over the overlap: D_1 resampled at view 2's pixels (``grid_1_in_2``,
    normalised coordinates of view 2's pixels in view 1, as grid_sample takes them), against a detached D_2."""
    warped = F.grid_sample(depth_1, grid_1_in_2, mode="bilinear", padding_mode="zeros", align_corners=False)
    ok = valid & torch.isfinite(warped) & torch.isfinite(depth_2)
    if not ok.any():
        return depth_1.sum() * 0.0
    return torch.abs(warped[ok] - depth_2.detach()[ok]).mean()


def ssim(x: Tensor, y: Tensor) -> Tensor:
    """Per-pixel SSIM of images [B, C, H, W] over 3x3 windows (reflection-padded), as Monodepth2 computes it."""
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x ** 2
    sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y ** 2
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    return ((2 * mu_x * mu_y + c1) * (2 * sigma_xy + c2)) / ((mu_x ** 2 + mu_y ** 2 + c1) * (sigma_x + sigma_y + c2))


def photometric_error(predicted: Tensor, target: Tensor, ssim_weight: float = 0.85) -> Tensor:
    """``w (1 - SSIM) / 2 + (1 - w) |a - b|`` (w = ``ssim_weight``, Monodepth2's 0.85), averaged over channels:
    [B, 1, H, W]."""
    l1 = (predicted - target).abs().mean(1, keepdim=True)
    if ssim_weight == 0.0:
        return l1
    structural = ((1 - ssim(predicted, target)) / 2).clamp(0, 1).mean(1, keepdim=True)
    return ssim_weight * structural + (1 - ssim_weight) * l1


def smoothness_loss(depth: Tensor, image: Tensor) -> Tensor:
    """Edge-aware smoothness of the mean-normalised inverse depth: ``|∂x d*| e^{-|∂x I|} + |∂y d*| e^{-|∂y I|}``."""
    disparity = 1.0 / depth.clamp_min(1e-3)
    disparity = disparity / disparity.mean((2, 3), keepdim=True).clamp_min(1e-6)
    dx, dy = (disparity[..., :, 1:] - disparity[..., :, :-1]).abs(), (disparity[..., 1:, :] - disparity[..., :-1, :]).abs()
    ix = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


#: the error given to a pixel a source frame does not see, so the per-pixel minimum never picks it
UNSEEN_ERROR = 10.0


def still_errors(target: Tensor, target_camera: Tensor, sources: list[tuple[Tensor, Tensor, Tensor]],
                 ssim_weight: float = 0.85) -> Tensor:
    """The per-pixel minimum over ``sources`` of the photometric error of each source unwarped (an identity
    motion: what a camera that did not move would see), [B, 1, H, W]: auto-masking's reference. No gradient."""
    from .warp import synthesize

    errors = []
    with torch.no_grad():
        ones = torch.ones_like(target[:, :1])
        identity = torch.eye(4, dtype=target.dtype, device=target.device).expand(target.shape[0], 4, 4)
        for image, camera, _ in sources:
            still, inside = synthesize(image, ones, target_camera, identity, camera)
            errors.append(torch.where(inside, photometric_error(still, target, ssim_weight),
                                      torch.full_like(ones, UNSEEN_ERROR)))
    return torch.cat(errors, 1).min(1, keepdim=True)[0]


def reprojection_errors(depth: Tensor, target: Tensor, target_camera: Tensor,
                        sources: list[tuple[Tensor, Tensor, Tensor]], minimum: bool = True,
                        ssim_weight: float = 0.85) -> Tensor:
    """The per-pixel minimum over ``sources`` of the photometric error of each source warped into the target at
    ``depth`` (``minimum`` False: the mean over the sources that see the pixel), [B, 1, H, W]. A source is (image
    [B, 3, Hs, Ws], camera [B, 6], source_from_target [B, 4, 4]); a pixel no source sees gets :data:`UNSEEN_ERROR`."""
    from .warp import synthesize

    errors, seen_by = [], []
    for image, camera, motion in sources:
        warped, seen = synthesize(image, depth, target_camera, motion, camera)
        errors.append(torch.where(seen, photometric_error(warped, target, ssim_weight), torch.full_like(depth, UNSEEN_ERROR)))
        seen_by.append(seen)
    errors = torch.cat(errors, 1)
    if minimum:
        return errors.min(1, keepdim=True)[0]
    seen = torch.cat(seen_by, 1).to(errors.dtype)
    count = seen.sum(1, keepdim=True)
    mean = (errors * seen).sum(1, keepdim=True) / count.clamp_min(1.0)
    return torch.where(count > 0, mean, torch.full_like(mean, UNSEEN_ERROR))


def view_synthesis_loss(depth: Tensor, target: Tensor, target_camera: Tensor,
                        sources: list[tuple[Tensor, Tensor, Tensor]], keep: Tensor | None = None,
                        still: Tensor | None = None,
                        config: ViewSynthesisConfig = ViewSynthesisConfig()) -> tuple[Tensor, Tensor]:
    """The photometric self-supervision of ``depth`` [B, 1, H, W]: the minimum reprojection error over the pixels
    that some source sees, that ``keep`` allows (pixels the augmentation changed are not in the neighbours) and,
    with ``config.automask``, where warping explains the pixel better than no motion (``still``:
    :func:`still_errors`, computed here when not given). Returns (loss, the mask used)."""
    error = reprojection_errors(depth, target, target_camera, sources, config.minimum, config.ssim_weight)
    used = torch.isfinite(error) & (error < UNSEEN_ERROR)
    if keep is not None:
        used = used & keep
    if config.automask:
        if still is None:
            still = still_errors(target, target_camera, sources, config.ssim_weight)
        used = used & (error < still)
    if not used.any():
        return depth.nan_to_num(0.0).sum() * 0.0, used
    return error[used].mean(), used


def ground_head_loss(logit: Tensor, ground: Tensor, not_ground: Tensor) -> Tensor:
    """The ground head's binary cross-entropy, the two classes weighted alike (a frame is mostly one or the other):
    ground = GT on the plane, not ground = GT standing above it (obstacles) and the sky; the band between is left
    out. Zero (with a gradient path) where a batch has neither."""
    terms = [F.binary_cross_entropy_with_logits(logit[region], torch.full_like(logit[region], target))
             for region, target in ((ground, 1.0), (not_ground, 0.0)) if region.any()]
    return sum(terms) / len(terms) if terms else logit.sum() * 0.0


def total_loss(out_1: dict[str, Tensor], out_2: dict[str, Tensor] | None, gt: Tensor, mask: Tensor,
               grid: Tensor | None, overlap: Tensor | None, weights: dict[str, float],
               sky: Tensor | None = None, sky_depth_m: float = 100.0,
               obstacles: Tensor | None = None, ground: Tensor | None = None,
               ground_depth: Tensor | None = None) -> tuple[Tensor, dict[str, float]]:
    """The weighted sum and its parts (as floats for logging). ``obstacles``: the GT pixels standing above the
    ground plane (:func:`~gvdepth_core.geometry.formulas.height_map`), for the ``obstacle`` weight; ``ground``: the GT pixels
    on it and ``ground_depth`` the analytic ground depth map, for the ``ground`` and ``ground_fused`` weights; with
    a ground head (``ground_logit`` in ``out_1``) ``ground`` and ``obstacles`` (and ``sky``) label it, for the
    ``ground_head`` weight."""
    parts = {"silog": silog_loss(out_1["depth"], gt, mask),
             "unc": uncertainty_l1_loss(out_1, gt, mask)}
    if obstacles is not None and weights.get("obstacle", 0.0) > 0:
        on = mask & obstacles
        parts["obstacle"] = silog_loss(out_1["depth"], gt, on) + uncertainty_l1_loss(out_1, gt, on) if on.any() \
            else out_1["depth"].sum() * 0.0
    if ground is not None and ground_depth is not None and weights.get("ground", 0.0) > 0:
        parts["ground"] = ground_loss(out_1["depth_vertical"], ground_depth, mask & ground)
    if ground is not None and ground_depth is not None and weights.get("ground_fused", 0.0) > 0:
        parts["ground_fused"] = ground_loss(out_1["depth"], ground_depth, mask & ground)
    if ground is not None and weights.get("ground_sigma", 0.0) > 0:
        parts["ground_sigma"] = cue_preference_loss(out_1, mask & ground, "vertical")
    if obstacles is not None and weights.get("obstacle_sigma", 0.0) > 0:
        parts["obstacle_sigma"] = cue_preference_loss(out_1, mask & obstacles, "focal")
    if sky is not None and weights.get("sky", 0.0) > 0:
        parts["sky"] = sky_loss(out_1, sky, sky_depth_m)
    if "ground_logit" in out_1 and weights.get("ground_head", 0.0) > 0 and ground is not None and obstacles is not None:
        not_ground = (mask & obstacles) | (sky if sky is not None else torch.zeros_like(mask))
        parts["ground_head"] = ground_head_loss(out_1["ground_logit"], mask & ground, not_ground)
    if out_2 is not None and grid is not None and overlap is not None:
        parts["con"] = consistency_loss(out_1["depth"], out_2["depth"], grid, overlap)
    loss = sum(weights.get(name, 0.0) * value for name, value in parts.items())
    return loss, {name: float(value.detach()) for name, value in parts.items()}
