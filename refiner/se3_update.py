"""The bounded residual pose update (Eq. 1 and Eq. 4), applied in the candidate's local frame.

xi = [dx, dy, dz, dwx, dwy, dwz] (metres, radians). The paper writes the update as a left
multiplication in the camera frame, T* = exp(xi^) T0 (Eq. 1). Here the same six numbers act in the
part frame, about the part's own origin (its centre of mass):

    R* = R0 Exp(dw),   t* = t0 + R0 dt,   i.e.  T* = T0 [Exp(dw) | dt]

so a rotation turns the part about itself instead of swinging it about the camera. The two are
related by the adjoint, exp(xi_cam^) T0 = T0 exp((Ad_{T0^-1} xi_cam)^); the local form keeps the
translation and rotation corrections decoupled, which is what lets Eq. 4 bound and gate them
independently (20 mm and 12 degrees by default).
"""
from __future__ import annotations

import math

import torch

XI_MAX = (0.020, 0.020, 0.020, math.radians(12.0), math.radians(12.0), math.radians(12.0))
"""The paper's correction clip: 20 mm per translation axis, 12 degrees per rotation axis."""


def so3_exp(w: torch.Tensor) -> torch.Tensor:
    """(B, 3) rotation vectors -> (B, 3, 3) rotation matrices (Rodrigues, stable near zero)."""
    theta = torch.linalg.norm(w, dim=-1, keepdim=True)
    small = theta < 1e-6
    safe = torch.where(small, torch.ones_like(theta), theta)
    k = w / safe
    K = torch.zeros(w.shape[0], 3, 3, dtype=w.dtype, device=w.device)
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(1, 2)
    s, c = torch.sin(theta)[..., None], torch.cos(theta)[..., None]
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand_as(K)
    R = eye + s * K + (1 - c) * (K @ K)
    # first-order form below 1e-6 rad keeps gradients finite at zero
    W = torch.zeros_like(K)
    W[:, 0, 1], W[:, 0, 2], W[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    W = W - W.transpose(1, 2)
    return torch.where(small[..., None], eye + W, R)


def bounded_residual(raw: torch.Tensor, gate_logits: torch.Tensor, xi_max=XI_MAX) -> torch.Tensor:
    """Eq. 4: xi = xi_max * tanh(raw) * sigmoid(gate), elementwise; (B, 6) each."""
    lim = torch.as_tensor(xi_max, dtype=raw.dtype, device=raw.device)
    return lim * torch.tanh(raw) * torch.sigmoid(gate_logits)


def apply_local_update(T0: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) T0 [Exp(dw) | dt]: the residual applied in the candidate's frame."""
    R0, t0 = T0[:, :3, :3], T0[:, :3, 3]
    out = T0.clone()
    out[:, :3, :3] = R0 @ so3_exp(xi[:, 3:])
    out[:, :3, 3] = t0 + (R0 @ xi[:, :3, None])[..., 0]
    return out
