"""OpdRcnn heads: a per-part `MotionHead`, an image-level `ExtrinsicHead` (OpdRcnn-O) and a torchvision
`RoIHeads` subclass that adds the motion branch.

The motion branch reads the 1024-d box-head features: while training those the parent computed for the
sampled proposals (its positives, as OPD), at inference those of the final detections (pooled again, like
torchvision's keypoint branch), and runs `MotionHead` on them. Motion type, axis and origin are per box and
class-agnostic, as in OPD.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models.detection.roi_heads import RoIHeads
from torchvision.ops import box_iou

from opdsynth.learn.model.frames import affine_inverse, matrix_from_vector12, transform_motion
from opdsynth.learn.model.losses import extrinsic_loss, motion_loss, zero_motion_losses

MOTION_FRAMES = ("camera", "world")
# How ExtrinsicHead's rotation block is made: free (OPD's: nine numbers as regressed, not a rotation in general)
# or gram_schmidt (its first two columns orthonormalised, the third their cross product: always a rotation) or
# look_at (the rotation of a camera with no roll looking at the object, world z up, as opdsynth renders every
# view: made from a regressed azimuth and elevation, two unit 2-vectors; see `look_at_columns`)
EXTRINSIC_ROTATIONS = ("free", "gram_schmidt", "look_at")
# look_at's start: the regressed 2-vectors are added to those of azimuth 0 and elevation 40 degrees (the middle
# of the most common view mode), so the first steps see a camera in front of the object
_LOOK_AT_START = (1.0, 0.0, 0.766, 0.643)
# the extrinsic head's normalisation: batch (OPD's BatchNorm: at a batch of 2 each image's pose depends on its
# batch partner in training and on running statistics at test) | group (GroupNorm: per image, the same in both)
EXTRINSIC_NORMS = ("batch", "group")
# the FPN level the extrinsic head reads: p2 (OPD's: the finest, stride 4) to p5 (stride 32); the FPN's keys
EXTRINSIC_LEVELS = {"p2": "0", "p3": "1", "p4": "2", "p5": "3"}
# A near miss: a proposal whose best box IoU with a GT part is in [NEAR_MISS_IOU, the matcher's 0.5), a piece of
# a part or a box over a part and its surroundings (Fast R-CNN's background range was [0.1, 0.5))
NEAR_MISS_IOU = 0.1


class MLP(nn.Sequential):
    """OPD's head shape: in -> 512 -> 128 -> 32 -> out, ReLU between, MSRA (kaiming) init of the hidden layers."""

    def __init__(self, in_features: int, out_features: int, hidden: Sequence[int] = (512, 128, 32)) -> None:
        layers: list[nn.Module] = []
        dims = [in_features, *hidden]
        for a, b in zip(dims[:-1], dims[1:], strict=True):
            layers += [nn.Linear(a, b), nn.ReLU(inplace=True)]
        layers.append(nn.Linear(dims[-1], out_features))
        super().__init__(*layers)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                nn.init.zeros_(m.bias)
        # A small last layer starts the regressions near zero, so the first steps (from scratch, at
        # the 8x and 15x loss weights) do not blow up.
        nn.init.normal_(layers[-1].weight, std=0.01)


class MotionHead(nn.Module):
    """Motion type logits (2), axis (3), origin (3) and optionally open/closed state logits (2)."""

    def __init__(self, in_features: int, state: bool = False) -> None:
        super().__init__()
        self.type_layer = MLP(in_features, 2)
        self.axis_layer = MLP(in_features, 3)
        self.origin_layer = MLP(in_features, 3)
        self.state_layer = MLP(in_features, 2) if state else None

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        out = {"type_logits": self.type_layer(x), "axis": self.axis_layer(x), "origin": self.origin_layer(x)}
        if self.state_layer is not None:
            out["state_logits"] = self.state_layer(x)
        return out


def _conv_bn_relu(in_ch: int, out_ch: int, kernel: int, stride: int, norm: str = "batch") -> list[nn.Module]:
    layer = nn.BatchNorm2d(out_ch) if norm == "batch" else nn.GroupNorm(min(32, out_ch), out_ch)
    return [nn.Conv2d(in_ch, out_ch, kernel, stride, kernel // 2, bias=False), layer, nn.ReLU(True)]


class ExtrinsicHead(nn.Module):
    """OPD's image-level camera-pose head on FPN p2: Conv(256,3,s2)-BN-ReLU-MaxPool-Conv(256,3,s2)-BN-ReLU-
    MaxPool-Conv(64,1)-BN-ReLU-Flatten(1024) -> MLP -> 12. The adaptive pool to 4x4 is the identity at OPD's
    256 px input and lets other image sizes (>= 64 px) reach the same 1024 features. With
    `rotation="gram_schmidt"` the 12-vector's rotation block is the Gram-Schmidt rotation of its first two
    regressed columns (the third regressed column is unused): the loss and the mapping of motion to the camera
    then see a rotation, never a skewed or scaled block. With `rotation="look_at"` it is the rotation of a
    camera with no roll (its x axis level, world z up) at the regressed azimuth and elevation (`look_at_columns`;
    four of the nine numbers are read): two degrees of freedom instead of three or nine, for data whose cameras
    have no roll, as every opdsynth render (training checks the GT poses: `check_look_at_poses`). With `norm="group"` each BatchNorm is a GroupNorm of 32
    groups (same parameter names and shapes, no running statistics): an image's pose then depends on that image
    alone, in training as at test. `level` names the FPN level it reads (`feature_key`: p2, OPD's, to p5; the same
    layers at every level, the adaptive pool making up for the smaller map)."""

    def __init__(
        self, in_channels: int = 256, rotation: str = "free", norm: str = "batch", level: str = "p2"
    ) -> None:
        super().__init__()
        if rotation not in EXTRINSIC_ROTATIONS:
            raise ValueError(f"unknown extrinsic rotation {rotation!r}; valid: {', '.join(EXTRINSIC_ROTATIONS)}")
        if norm not in EXTRINSIC_NORMS:
            raise ValueError(f"unknown extrinsic norm {norm!r}; valid: {', '.join(EXTRINSIC_NORMS)}")
        if level not in EXTRINSIC_LEVELS:
            raise ValueError(f"unknown extrinsic level {level!r}; valid: {', '.join(EXTRINSIC_LEVELS)}")
        self.rotation = rotation
        self.feature_key = EXTRINSIC_LEVELS[level]
        self.features = nn.Sequential(
            *_conv_bn_relu(in_channels, 256, 3, 2, norm),
            nn.MaxPool2d(2, 2, ceil_mode=True),
            *_conv_bn_relu(256, 256, 3, 2, norm),
            nn.MaxPool2d(2, 2, ceil_mode=True),
            nn.AdaptiveAvgPool2d((4, 4)),
            *_conv_bn_relu(256, 64, 1, 1, norm),
            nn.Flatten(),
        )
        self.predictor = MLP(64 * 4 * 4, 12)

    def forward(self, p2: torch.Tensor) -> torch.Tensor:
        out = self.predictor(self.features(p2))
        if self.rotation == "free":
            return out
        if self.rotation == "look_at":
            start = out.new_tensor(_LOOK_AT_START).float()
            azimuth, elevation = (out[:, 0:4].float() + start).split(2, dim=1)
            return torch.cat([look_at_columns(azimuth, elevation).to(out.dtype), out[:, 9:12]], dim=1)
        # the two columns start near the identity's (the last layer starts near zero): unit length, so the
        # normalisation's gradient (1 / length) is tame from the first step
        a = out[:, 0:3].float() + out.new_tensor([1.0, 0.0, 0.0]).float()
        b = out[:, 3:6].float() + out.new_tensor([0.0, 1.0, 0.0]).float()
        return torch.cat([gram_schmidt_columns(a, b).to(out.dtype), out[:, 9:12]], dim=1)


def gram_schmidt_columns(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B, 3) and (B, 3) -> (B, 9): the columns c1, c2, c3 of the rotation whose first column is a's direction
    and whose first two span a and b (c3 = c1 x c2, so the determinant is +1)."""
    c1 = F.normalize(a, dim=-1, eps=1e-8)
    c2 = F.normalize(b - (c1 * b).sum(-1, keepdim=True) * c1, dim=-1, eps=1e-8)
    return torch.cat([c1, c2, torch.cross(c1, c2, dim=-1)], dim=-1)


def look_at_columns(azimuth: torch.Tensor, elevation: torch.Tensor) -> torch.Tensor:
    """(B, 2) and (B, 2), each (cos, sin) up to scale -> (B, 9): the columns of R in T_world_cam of a camera at
    azimuth a and elevation e looking at the object with no roll (`render.plan.sample_view`'s convention: a = 0
    in front, the front facing -x; world z up): x = (sin a, -cos a, 0) level, z = the direction from the object
    to the camera (-cos e cos a, -cos e sin a, sin e), y = z x x (camera up)."""
    ca, sa = F.normalize(azimuth, dim=-1, eps=1e-8).unbind(-1)
    ce, se = F.normalize(elevation, dim=-1, eps=1e-8).unbind(-1)
    x = torch.stack([sa, -ca, torch.zeros_like(ca)], dim=-1)
    z = torch.stack([-ce * ca, -ce * sa, se], dim=-1)
    return torch.cat([x, torch.cross(z, x, dim=-1), z], dim=-1)


# the largest camera roll (degrees: the camera x axis's angle out of the level plane) that `look_at` accepts in
# the GT poses it trains on; opdsynth's renders have none (float rounding only)
LOOK_AT_MAX_ROLL_DEG = 0.5


def check_look_at_poses(vec12s: torch.Tensor, names: Sequence[str]) -> None:
    """Refuse GT poses (N, 12) that a `look_at` head cannot express: a camera with roll (its x axis out of the
    level plane, world z up). NaN poses (images without one) are skipped. The error names the first bad image."""
    roll = torch.rad2deg(torch.asin(vec12s[:, 2].abs().clamp(max=1.0)))
    bad = [i for i in range(len(names)) if torch.isfinite(roll[i]) and roll[i] > LOOK_AT_MAX_ROLL_DEG]
    if bad:
        raise ValueError(
            f"extrinsic_rotation 'look_at' needs cameras with no roll (world z up), as opdsynth renders them; "
            f"{len(bad)} of {len(names)} training images have more than {LOOK_AT_MAX_ROLL_DEG} degrees, the first "
            f"{names[bad[0]]!r} {float(roll[bad[0]]):.2f} degrees: train with extrinsic_rotation 'free' or 'gram_schmidt'"
        )


def motion_inference(
    outputs: dict[str, torch.Tensor], boxes_per_image: Sequence[int]
) -> list[dict[str, torch.Tensor]]:
    """Per-image motion predictions: type = argmax, unit axis, origin (and closed-state probability)."""
    n = sum(boxes_per_image)
    type_prob = F.softmax(outputs["type_logits"], dim=-1).reshape(n, 2)
    fields = {
        "motion_type": type_prob.argmax(dim=-1),
        "motion_type_scores": type_prob,
        "motion_axis": F.normalize(outputs["axis"].reshape(n, 3), dim=-1, eps=1e-12),
        "motion_origin": outputs["origin"].reshape(n, 3),
    }
    if "state_logits" in outputs:
        fields["motion_closed_score"] = F.softmax(outputs["state_logits"].reshape(n, 2), dim=-1)[:, 1]
    split = {k: v.split(list(boxes_per_image)) for k, v in fields.items()}
    return [{k: split[k][i] for k in fields} for i in range(len(boxes_per_image))]


class MotionRoIHeads(RoIHeads):
    """torchvision's RoIHeads plus the motion branch and, for OpdRcnn-O, the extrinsic branch.

    Targets carry `motion_type` (N,), `motion_axis` (N, 3), `motion_origin` (N, 3) in the camera frame,
    `motion_closed` (N,), `motion_valid` () and `extrinsic` (12,). With `motion_frame="world"` the GT
    motion is mapped to the world frame by the GT extrinsic for the loss, and predictions are mapped back
    to the camera frame with the inverse of the predicted extrinsic.
    """

    def __init__(
        self,
        *args,
        motion_head: MotionHead,
        extrinsic_head: ExtrinsicHead | None = None,
        motion_frame: str = "camera",
        motion_weights: tuple[float, float, float] = (1.0, 8.0, 8.0),
        extrinsic_weight: float = 15.0,
        extrinsic_beta: float = 1.0,
        state_weight: float = 1.0,
        axis_loss: str = "signed",
        near_miss_fraction: float = 0.0,
        **kwargs,
    ) -> None:
        super().__init__(*args, **kwargs)
        if not 0.0 <= near_miss_fraction <= 1.0:
            raise ValueError(f"near_miss_fraction must be in [0, 1], got {near_miss_fraction}")
        # the share of each image's sampled negatives drawn from its near misses (0: torchvision's uniform draw)
        self.near_miss_fraction = near_miss_fraction
        self._best_iou: list[torch.Tensor] | None = None
        if motion_frame not in MOTION_FRAMES:
            raise ValueError(f"unknown motion_frame {motion_frame!r}; valid: {', '.join(MOTION_FRAMES)}")
        if motion_frame == "world" and extrinsic_head is None:
            raise ValueError("motion_frame='world' needs an extrinsic_head to map predictions back to the camera")
        self.motion_head = motion_head
        self.extrinsic_head = extrinsic_head
        self.motion_frame = motion_frame
        self.motion_weights = tuple(motion_weights)
        self.extrinsic_weight = extrinsic_weight
        self.extrinsic_beta = extrinsic_beta
        self.state_weight = state_weight
        self.axis_loss = axis_loss
        self._samples: tuple | None = None
        self._box_features_of_samples: torch.Tensor | None = None
        self.box_head.register_forward_hook(self._keep_box_features)

    def _keep_box_features(self, module, inputs, output) -> None:
        # While training, the parent's box head runs once on the sampled proposals: keep its output so
        # the motion branch reads the positives' features instead of pooling them again (as OPD does).
        if self.training:
            self._box_features_of_samples = output

    def assign_targets_to_proposals(self, proposals, gt_boxes, gt_labels):
        matched_idxs, labels = super().assign_targets_to_proposals(proposals, gt_boxes, gt_labels)
        if self.near_miss_fraction > 0:  # each proposal's best IoU with a GT part, for subsample
            self._best_iou = [
                box_iou(g, p).max(dim=0).values if g.numel() else p.new_zeros(len(p))
                for p, g in zip(proposals, gt_boxes, strict=True)
            ]
        return matched_idxs, labels

    def subsample(self, labels):
        """torchvision's draw (positives up to the positive fraction, the rest negatives, uniformly) unless
        `near_miss_fraction` > 0: then that share of each image's negatives is drawn from its near misses (best
        IoU with a part in [NEAR_MISS_IOU, 0.5)) and the rest from the other negatives, either topped up from
        the other when it has too few. The same counts as torchvision's."""
        best, self._best_iou = self._best_iou, None
        if best is None:
            return super().subsample(labels)
        sampler = self.fg_bg_sampler
        sampled = []
        for lab, iou in zip(labels, best, strict=True):
            pos = torch.where(lab >= 1)[0]
            neg = torch.where(lab == 0)[0]
            num_pos = min(int(sampler.batch_size_per_image * sampler.positive_fraction), pos.numel())
            num_neg = min(sampler.batch_size_per_image - num_pos, neg.numel())
            near = iou[neg] >= NEAR_MISS_IOU
            near_neg, far_neg = neg[near], neg[~near]
            n_near = min(round(num_neg * self.near_miss_fraction), near_neg.numel())
            n_far = min(num_neg - n_near, far_neg.numel())
            n_near = min(num_neg - n_far, near_neg.numel())  # too few far ones: more near misses
            keep = [
                pos[torch.randperm(pos.numel(), device=pos.device)[:num_pos]],
                near_neg[torch.randperm(near_neg.numel(), device=pos.device)[:n_near]],
                far_neg[torch.randperm(far_neg.numel(), device=pos.device)[:n_far]],
            ]
            sampled.append(torch.sort(torch.cat(keep)).values)
        return sampled

    def select_training_samples(self, proposals, targets):
        # The one hook into the parent's forward: remember the sampled proposals for the motion branch.
        proposals, matched_idxs, labels, regression_targets = super().select_training_samples(proposals, targets)
        self._samples = (proposals, matched_idxs, labels)
        return proposals, matched_idxs, labels, regression_targets

    def forward(self, features, proposals, image_shapes, targets=None):
        result, losses = super().forward(features, proposals, image_shapes, targets)
        if self.training:
            samples, self._samples = self._samples, None
            box_features, self._box_features_of_samples = self._box_features_of_samples, None
            losses.update(self._motion_losses(features, image_shapes, targets, box_features, *samples))
        else:
            self._add_motion_predictions(features, image_shapes, result)
        return result, losses

    def _box_features(self, features, boxes, image_shapes) -> torch.Tensor:
        return self.box_head(self.box_roi_pool(features, boxes, image_shapes))

    def _motion_losses(self, features, image_shapes, targets, box_features, proposals, matched_idxs, labels):
        losses: dict[str, torch.Tensor] = {}
        valid = torch.stack([t["motion_valid"].to(torch.bool).reshape(()) for t in targets])
        if self.motion_frame == "world":  # world-frame targets need the GT extrinsic
            valid = valid & torch.stack([torch.isfinite(t["extrinsic"]).all() for t in targets])
        if self.extrinsic_head is not None:
            pred = self.extrinsic_head(features[self.extrinsic_head.feature_key])
            gt = torch.stack([t["extrinsic"] for t in targets]).to(pred.dtype)
            losses.update(extrinsic_loss(pred, gt, valid, self.extrinsic_weight, self.extrinsic_beta))

        boxes, rows, gt_type, gt_axis, gt_origin, gt_state = [], [], [], [], [], []
        num_sampled = offset = 0
        for i, t in enumerate(targets):
            pos = torch.where(labels[i] > 0)[0] if bool(valid[i]) else labels[i].new_zeros(0)
            num_sampled += int(labels[i].numel()) if bool(valid[i]) else 0
            boxes.append(proposals[i][pos])
            rows.append(pos + offset)
            offset += int(labels[i].numel())
            idx = matched_idxs[i][pos]
            axis, origin = t["motion_axis"], t["motion_origin"]
            if self.motion_frame == "world" and len(idx) > 0:
                axis, origin = transform_motion(axis, origin, matrix_from_vector12(t["extrinsic"]))
            gt_type.append(t["motion_type"][idx])
            gt_axis.append(axis[idx])
            gt_origin.append(origin[idx])
            gt_state.append(t["motion_closed"][idx])
        with_state = self.motion_head.state_layer is not None
        if sum(len(b) for b in boxes) == 0:
            losses.update(
                zero_motion_losses(torch.cat([p.flatten() for p in self.motion_head.parameters()]), with_state)
            )
            return losses
        if box_features is not None and box_features.shape[0] == offset:
            box_features = box_features[torch.cat(rows)]
        else:  # the box head was swapped for one without the hook
            box_features = self._box_features(features, boxes, image_shapes)
        out = self.motion_head(box_features)
        losses.update(
            motion_loss(
                out["type_logits"],
                out["axis"],
                out["origin"],
                torch.cat(gt_type),
                torch.cat(gt_axis),
                torch.cat(gt_origin),
                num_sampled,
                self.motion_weights,
                out.get("state_logits"),
                torch.cat(gt_state) if with_state else None,
                self.state_weight,
                self.axis_loss,
            )
        )
        return losses

    def _add_motion_predictions(self, features, image_shapes, result) -> None:
        boxes = [r["boxes"] for r in result]
        counts = [len(b) for b in boxes]
        if sum(counts) > 0:
            out = self.motion_head(self._box_features(features, boxes, image_shapes))
        else:
            ref = features["0"]
            out = {"type_logits": ref.new_zeros(0, 2), "axis": ref.new_zeros(0, 3), "origin": ref.new_zeros(0, 3)}
            if self.motion_head.state_layer is not None:
                out["state_logits"] = ref.new_zeros(0, 2)
        per_image = motion_inference(out, counts)
        extrinsics = (
            self.extrinsic_head(features[self.extrinsic_head.feature_key])
            if self.extrinsic_head is not None
            else None
        )
        for i, (r, m) in enumerate(zip(result, per_image, strict=True)):
            if extrinsics is not None:
                r["extrinsic"] = extrinsics[i]
                if self.motion_frame == "world":
                    cam_from_world = affine_inverse(matrix_from_vector12(extrinsics[i].float()))
                    m["motion_axis"], m["motion_origin"] = transform_motion(
                        m["motion_axis"], m["motion_origin"], cam_from_world, normalise=True
                    )
            r.update(m)
