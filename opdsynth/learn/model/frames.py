"""Frame changes of motion parameters, in torch (batched, differentiable).

OPD's extrinsic is camera-to-world (`T_world_cam`), stored column-major; its 12-vector is
`[R[:,0], R[:,1], R[:,2], t]`, i.e. entries [0:3], [4:7], [8:11], [12:15] of the 16 numbers.
"""

from __future__ import annotations

import torch


def matrix_from_vector12(vec12: torch.Tensor) -> torch.Tensor:
    """(..., 12) -> (..., 4, 4) affine matrices `[R | t; 0 0 0 1]`."""
    if vec12.shape[-1] != 12:
        raise ValueError(f"expected a trailing dimension of 12, got shape {tuple(vec12.shape)}")
    rt = vec12.reshape(*vec12.shape[:-1], 4, 3).transpose(-1, -2)  # (..., 3, 4) = [R | t]
    bottom = torch.zeros(*vec12.shape[:-1], 1, 4, dtype=vec12.dtype, device=vec12.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([rt, bottom], dim=-2)


def vector12_from_matrix(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 4, 4) -> (..., 12), the inverse of `matrix_from_vector12`."""
    return matrix[..., :3, :].transpose(-1, -2).reshape(*matrix.shape[:-2], 12)


def affine_inverse(matrix: torch.Tensor) -> torch.Tensor:
    """Inverse of (..., 4, 4) affine matrices. A predicted rotation block need not be orthonormal, or even
    invertible early in training, so the 3x3 block goes through the pseudo-inverse."""
    a_inv = torch.linalg.pinv(matrix[..., :3, :3])
    t_inv = -(a_inv @ matrix[..., :3, 3:4])
    out = torch.zeros_like(matrix)
    out[..., :3, :3] = a_inv
    out[..., :3, 3:4] = t_inv
    out[..., 3, 3] = 1.0
    return out


def transform_motion(
    axis: torch.Tensor, origin: torch.Tensor, matrix: torch.Tensor, normalise: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """Map axes (N, 3) and origins (N, 3) by one affine (4, 4): origin -> T·[o, 1], axis -> A·a
    (= T·[o+a, 1] − T·[o, 1]). `normalise` rescales the mapped axes to unit length."""
    a = matrix[:3, :3].to(axis.dtype)
    t = matrix[:3, 3].to(origin.dtype)
    axis_out = axis @ a.T
    if normalise:
        axis_out = torch.nn.functional.normalize(axis_out, dim=-1, eps=1e-12)
    return axis_out, origin @ a.T + t
