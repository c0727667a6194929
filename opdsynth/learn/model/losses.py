"""Motion and extrinsic losses of OpdRcnn (OPD's `MotionOutputLayers` and `motion_rcnn.py`).

As in OPD, the per-proposal losses are summed over the foreground proposals of the images whose
motion is valid and divided by the number of proposals sampled in those images, so an image with no
ground-truth part contributes exactly zero. Keys start with `loss_motion_`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

ROTATION = 0
SMOOTH_L1_BETA = 1.0
# "signed": OPD's smooth L1 to the unit GT axis. "line": the smaller of the losses to +axis and -axis, as the
# metric's sign-agnostic axis angle: a door hinged left (+z) and one hinged right (-z) look alike, and the signed
# loss pulls their shared prediction towards the mean of the two, an axis at 90 degrees from both.
AXIS_LOSSES = ("signed", "line")


def motion_loss(
    type_logits: torch.Tensor,
    axis_pred: torch.Tensor,
    origin_pred: torch.Tensor,
    gt_type: torch.Tensor,
    gt_axis: torch.Tensor,
    gt_origin: torch.Tensor,
    num_sampled: int,
    weights: tuple[float, float, float] = (1.0, 8.0, 8.0),
    state_logits: torch.Tensor | None = None,
    gt_state: torch.Tensor | None = None,
    state_weight: float = 1.0,
    axis_loss: str = "signed",
) -> dict[str, torch.Tensor]:
    """Weighted motion losses of P foreground proposals.

    type_logits (P, 2) against gt_type (P,) in {0 rotation, 1 translation}: cross entropy.
    axis_pred (P, 3), L2-normalised, against the unit gt_axis (P, 3): smooth L1 (`axis_loss` "line": to the
    nearer of gt_axis and -gt_axis).
    origin_pred (P, 3) against gt_origin (P, 3), rotation GT only: smooth L1.
    state_logits (P, 2) against gt_state (P,) in {0 open, 1 closed, -1 unknown}: cross entropy.
    `num_sampled` is the normaliser (proposals sampled in the motion-valid images); 0 is taken as 1.
    """
    p = type_logits.shape[0]
    for name, t, cols in (
        ("axis_pred", axis_pred, 3),
        ("origin_pred", origin_pred, 3),
        ("gt_axis", gt_axis, 3),
        ("gt_origin", gt_origin, 3),
        ("type_logits", type_logits, 2),
    ):
        if t.shape != (p, cols):
            raise ValueError(f"{name} must have shape ({p}, {cols}), got {tuple(t.shape)}")
    if gt_type.shape != (p,):
        raise ValueError(f"gt_type must have shape ({p},), got {tuple(gt_type.shape)}")
    # float32 whatever autocast made the head outputs: the losses are small sums that half precision rounds
    type_logits, axis_pred, origin_pred = type_logits.float(), axis_pred.float(), origin_pred.float()
    gt_axis, gt_origin = gt_axis.float(), gt_origin.float()
    norm = float(max(int(num_sampled), 1))
    w_type, w_axis, w_origin = weights
    loss_type = F.cross_entropy(type_logits, gt_type, reduction="sum") / norm
    if axis_loss not in AXIS_LOSSES:
        raise ValueError(f"unknown axis_loss {axis_loss!r}; valid: {', '.join(AXIS_LOSSES)}")
    axis_unit = F.normalize(axis_pred, dim=1, eps=1e-12)
    per_axis = F.smooth_l1_loss(axis_unit, gt_axis, reduction="none", beta=SMOOTH_L1_BETA).sum(dim=1)
    if axis_loss == "line":
        flipped = F.smooth_l1_loss(axis_unit, -gt_axis, reduction="none", beta=SMOOTH_L1_BETA).sum(dim=1)
        per_axis = torch.minimum(per_axis, flipped)
    loss_axis = per_axis.sum() / norm
    rotation = gt_type == ROTATION
    loss_origin = (
        F.smooth_l1_loss(origin_pred[rotation], gt_origin[rotation], reduction="sum", beta=SMOOTH_L1_BETA) / norm
    )
    losses = {
        "loss_motion_type": w_type * loss_type,
        "loss_motion_axis": w_axis * loss_axis,
        "loss_motion_origin": w_origin * loss_origin,
    }
    if state_logits is not None:
        if gt_state is None:
            raise ValueError("state_logits given without gt_state")
        known = gt_state >= 0
        state_logits = state_logits.float()
        loss_state = F.cross_entropy(state_logits[known], gt_state[known], reduction="sum") / norm
        losses["loss_motion_state"] = state_weight * loss_state
    return losses


def extrinsic_loss(
    pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor, weight: float = 15.0, beta: float = SMOOTH_L1_BETA
) -> dict[str, torch.Tensor]:
    """Smooth L1 (mean) between predicted and GT extrinsic 12-vectors (B, 12) of the valid images. OPD's beta is
    1: a rotation entry off by 0.1 (about 6 degrees) then costs 0.005, a quadratic pull too weak to reach the
    axis metric's 10 degrees; a small beta keeps the pull linear down to it."""
    if pred.shape != gt.shape or pred.shape[-1] != 12:
        raise ValueError(
            f"pred and gt must both have shape (B, 12), got {tuple(pred.shape)} and {tuple(gt.shape)}"
        )
    pred, gt = pred.float(), gt.float()
    valid = valid.to(torch.bool) & torch.isfinite(gt).all(dim=1)
    if not bool(valid.any()):
        return {"loss_motion_extrinsic": pred.sum() * 0.0 + 0.0}  # + 0.0 turns a -0.0 into 0.0
    loss = F.smooth_l1_loss(pred[valid], gt[valid], reduction="mean", beta=beta)
    return {"loss_motion_extrinsic": weight * loss}


def zero_motion_losses(reference: torch.Tensor, with_state: bool) -> dict[str, torch.Tensor]:
    """Exact zeros, attached to the graph through `reference`, for a batch with no motion target."""
    zero = reference.sum() * 0.0 + 0.0  # + 0.0 turns a -0.0 into 0.0
    keys = ["loss_motion_type", "loss_motion_axis", "loss_motion_origin"] + (
        ["loss_motion_state"] if with_state else []
    )
    return {k: zero for k in keys}
