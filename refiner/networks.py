"""Refiner networks on pooled candidate features: WaveletKAN (the paper's), its ablations, and an MLP.

Forward: CandidateInputs + context -> pooled features (with a learned, bounded temperature for the
soft correspondences) -> trunk -> bounded, gated residual xi (Eq. 4) and a confidence.

    h      = [context, correspondence statistics]     (what the gate sees)
    z_L    = trunk(LayerNorm([pooled, context]))      (WaveletKAN layers, or an MLP)
    g      = sigmoid(W_c h + b_c)
    xi     = xi_max * tanh(W_r z_L + b_r) * g
    conf   = sigmoid(w_c . z_L + b)
"""
from __future__ import annotations

import dataclasses

import torch
from torch import nn

from refiner.features import POOLED_FEATURES, CandidateInputs, pooled_features
from refiner.inputs import CONTEXT_FEATURES
from refiner.se3_update import bounded_residual
from refiner.wavelet_kan import ResidualNorm, WaveletKANLayer


@dataclasses.dataclass(frozen=True)
class NetConfig:
    """Architecture switches; the ablations of the paper's Fig. 5(a) flip one each."""

    kind: str = "waveletkan"
    """'waveletkan' or 'mlp'."""
    width: int = 48
    atoms: int = 4
    wavelet: bool = True
    """False: linear edges only (no-wavelet ablation)."""
    gate: bool = True
    """False: g = 1 (no-gate ablation)."""
    soft_corr: bool = True
    """False: hard nearest neighbours, unweighted pooling (no-soft-corr ablation)."""
    scale_reg: bool = True
    """False: no scale regulariser in the loss (no-scale-reg ablation)."""
    context: bool = True
    """False: the bin-context vector is zeroed (no-context ablation)."""
    tau_min_m: float = 0.001
    tau_max_m: float = 0.02


class RefinerNet(nn.Module):
    """Pooled-feature refiner; returns (xi (B, 6), confidence (B,))."""

    def __init__(self, cfg: NetConfig = NetConfig()):
        super().__init__()
        self.cfg = cfg
        n_in = POOLED_FEATURES + CONTEXT_FEATURES
        self.norm_in = nn.BatchNorm1d(n_in, affine=False)  # fixed standardisation at inference; keeps magnitudes
        w = cfg.width
        if cfg.kind == "waveletkan":
            self.trunk = nn.Sequential(
                ResidualNorm(WaveletKANLayer(n_in, w, cfg.atoms, wavelet=cfg.wavelet), w),
                ResidualNorm(WaveletKANLayer(w, w, cfg.atoms, wavelet=cfg.wavelet), w))
        elif cfg.kind == "mlp":
            self.trunk = nn.Sequential(nn.Linear(n_in, 2 * w), nn.SiLU(), nn.LayerNorm(2 * w),
                                       nn.Linear(2 * w, 2 * w), nn.SiLU(), nn.LayerNorm(2 * w))
            w = 2 * w
        else:
            raise ValueError(f"unknown network kind {cfg.kind!r}; use 'waveletkan' or 'mlp'")
        self.residual = nn.Linear(w, 6)
        self.gate = nn.Linear(CONTEXT_FEATURES + 12, 6)
        self.confidence = nn.Linear(w, 1)
        self.raw_tau = nn.Parameter(torch.zeros(()))
        nn.init.zeros_(self.residual.weight)
        nn.init.zeros_(self.residual.bias)

    @property
    def tau_m(self) -> torch.Tensor:
        """Soft-correspondence temperature, bounded to [tau_min, tau_max]."""
        c = self.cfg
        return c.tau_min_m + (c.tau_max_m - c.tau_min_m) * torch.sigmoid(self.raw_tau)

    def forward(self, inputs: CandidateInputs, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c = self.cfg
        pooled = pooled_features(inputs, self.tau_m, hard=not c.soft_corr, confidence_weighted=c.soft_corr)
        ctx = context if c.context else torch.zeros_like(context)
        z = self.trunk(self.norm_in(torch.cat([pooled, ctx], dim=1)))
        corr_stats = pooled[:, -30:-18]  # trimmed residuals, percentiles, support, confidence, coverage
        g_logits = self.gate(torch.cat([ctx, corr_stats], dim=1)) if c.gate else torch.full_like(z[:, :6], 30.0)
        xi = bounded_residual(self.residual(z), g_logits)
        return xi, torch.sigmoid(self.confidence(z))[:, 0]
