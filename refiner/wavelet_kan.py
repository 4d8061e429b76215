"""Wavelet Kolmogorov-Arnold layers (the paper's Eq. 3) in two forms, and the scale regulariser.

Eq. 3:  z_j = sum_i [ a_ij x_i + sum_m b_ijm psi((x_i - mu_ijm) / s_ijm) ]

- :class:`WaveletKANLayerLiteral` learns a shift and scale per edge and atom (i, j, m), evaluating
  psi on a (batch, out, in, atoms) tensor: Eq. 3 exactly, and slow at large widths.
- :class:`WaveletKANLayer` (the fast form) shares shifts and scales per input and atom (i, m):
  psi is evaluated on (batch, in, atoms) and the layer becomes one matrix product with coefficients
  b of shape (in * atoms, out). It is Eq. 3 with mu_ijm = mu_im and s_ijm = s_im.

The mother wavelet is the Mexican hat (Ricker) psi(u) = (1 - u^2) exp(-u^2 / 2).
Scales are parameterised as s = s_min + softplus(raw) so that they stay positive;
:func:`scale_regulariser` penalises scales approaching s_min (degenerate high-frequency atoms).
"""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


def mexican_hat(u: torch.Tensor) -> torch.Tensor:
    """psi(u) = (1 - u^2) exp(-u^2 / 2), elementwise."""
    u2 = u * u
    return (1.0 - u2) * torch.exp(-0.5 * u2)


def _init_shifts(in_features: int, atoms: int, extra: tuple = ()) -> torch.Tensor:
    """Shifts spread over [-1.5, 1.5] (inputs are normalised), one row per input."""
    base = torch.linspace(-1.5, 1.5, atoms) if atoms > 1 else torch.zeros(1)
    return base.expand(*extra, in_features, atoms).clone() if extra else base.expand(in_features, atoms).clone()


def _raw_for_scale(scale: float, s_min: float) -> float:
    """softplus^-1(scale - s_min)."""
    return math.log(math.expm1(scale - s_min))


class WaveletKANLayer(nn.Module):
    """Fast WaveletKAN layer: (B, in) -> (B, out), atoms shared per input.

    Parameters: a (in, out) linear weights, b (in * atoms, out) wavelet coefficients, mu and raw
    scales (in, atoms), and an output bias.
    """

    def __init__(self, in_features: int, out_features: int, atoms: int = 4, s_min: float = 0.05,
                 wavelet: bool = True):
        super().__init__()
        self.in_features, self.out_features, self.atoms, self.s_min = in_features, out_features, atoms, s_min
        self.wavelet = wavelet
        self.linear = nn.Linear(in_features, out_features)
        if wavelet:
            init_scale = 3.0 / max(atoms, 1)
            self.mu = nn.Parameter(_init_shifts(in_features, atoms))
            self.raw_scale = nn.Parameter(torch.full((in_features, atoms), _raw_for_scale(init_scale, s_min)))
            self.b = nn.Parameter(torch.randn(in_features * atoms, out_features) / math.sqrt(in_features * atoms))

    @property
    def scale(self) -> torch.Tensor:
        return self.s_min + F.softplus(self.raw_scale)

    def basis(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in * atoms) wavelet responses psi((x_i - mu_im) / s_im)."""
        u = (x.unsqueeze(-1) - self.mu) / self.scale
        return mexican_hat(u).flatten(1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.linear(x)
        if self.wavelet:
            out = out + self.basis(x) @ self.b
        return out


class WaveletKANLayerLiteral(nn.Module):
    """Eq. 3 taken literally: a shift and scale per edge (i, j) and atom m. (B, in) -> (B, out)."""

    def __init__(self, in_features: int, out_features: int, atoms: int = 4, s_min: float = 0.05):
        super().__init__()
        self.in_features, self.out_features, self.atoms, self.s_min = in_features, out_features, atoms, s_min
        self.linear = nn.Linear(in_features, out_features)
        init_scale = 3.0 / max(atoms, 1)
        self.mu = nn.Parameter(_init_shifts(in_features, atoms, extra=(out_features,)))  # (out, in, atoms)
        self.raw_scale = nn.Parameter(torch.full((out_features, in_features, atoms), _raw_for_scale(init_scale, s_min)))
        self.b = nn.Parameter(torch.randn(out_features, in_features, atoms) / math.sqrt(in_features * atoms))

    @property
    def scale(self) -> torch.Tensor:
        return self.s_min + F.softplus(self.raw_scale)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        u = (x[:, None, :, None] - self.mu) / self.scale  # (B, out, in, atoms)
        return self.linear(x) + (mexican_hat(u) * self.b).sum(dim=(2, 3))

    @classmethod
    def from_fast(cls, fast: WaveletKANLayer) -> "WaveletKANLayerLiteral":
        """The literal layer computing the same function as a fast one (shifts, scales tied per input)."""
        lit = cls(fast.in_features, fast.out_features, fast.atoms, fast.s_min).to(fast.b.dtype)
        with torch.no_grad():
            lit.linear.load_state_dict(fast.linear.state_dict())
            lit.mu.copy_(fast.mu.expand(fast.out_features, -1, -1))
            lit.raw_scale.copy_(fast.raw_scale.expand(fast.out_features, -1, -1))
            lit.b.copy_(fast.b.reshape(fast.in_features, fast.atoms, fast.out_features).permute(2, 0, 1))
        return lit


class ResidualNorm(nn.Module):
    """The paper's small residual normalisation block: LayerNorm(x + f(x)) (or of f(x) when widths differ)."""

    def __init__(self, layer: nn.Module, width: int):
        super().__init__()
        self.layer, self.norm = layer, nn.LayerNorm(width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.layer(x)
        return self.norm(y + x if y.shape == x.shape else y)


def scale_regulariser(module: nn.Module, s_ref: float = 0.2) -> torch.Tensor:
    """Omega(s): mean over all wavelet scales of relu(log(s_ref / s))^2, zero for scales >= s_ref."""
    terms = [torch.relu(torch.log(s_ref / m.scale)).pow(2).mean() for m in module.modules()
             if isinstance(m, (WaveletKANLayer, WaveletKANLayerLiteral)) and getattr(m, "wavelet", True)]
    return torch.stack(terms).mean() if terms else torch.zeros(())
