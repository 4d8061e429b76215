"""Refiner networks on candidate features: WaveletKAN (the paper's), its ablations, an MLP and a transformer.

Forward: CandidateInputs + context -> features (per-point, and pooled with a learned, bounded
temperature for the soft correspondences) -> trunk -> bounded, gated residual xi (Eq. 4) and a
confidence. All kinds share the features, the gate and the head; only the trunk differs.

    h      = [context, correspondence statistics]     (what the gate sees)
    e      = [wmean_i phi(f_i), max_i phi(f_i)]       (waveletkan-points only: phi two WaveletKAN
                                                       layers applied to every point's features)
    z_L    = trunk(norm([pooled, e, context]))        (WaveletKAN layers, or an MLP; the transformer
                                                       also attends over the per-point features)
    g      = sigmoid(W_c h + b_c)
    xi     = xi_max * tanh(W_r z_L + b_r) * g      (translation rows scaled by radius / xi_max)
    conf   = sigmoid(w_c . z_L + b)
"""
from __future__ import annotations

import dataclasses

import torch
from torch import nn

from refiner.features import (POINT_FEATURES, POOLED_FEATURES, CandidateInputs, point_features, pooled_features,
                               pooling_weights, swap_statistics, weighted_mean)
from refiner.inputs import CONTEXT_FEATURES
from refiner.se3_update import XI_MAX, bounded_residual
from refiner.wavelet_kan import ResidualNorm, WaveletKANLayer


@dataclasses.dataclass(frozen=True)
class NetConfig:
    """Architecture switches; the ablations of the paper's Fig. 5(a) flip one each."""

    kind: str = "waveletkan"
    """'waveletkan', 'mlp' or 'transformer'."""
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
    point_width: int = 0
    """WaveletKAN only: width of a per-point WaveletKAN embedding of the point features (shared by
    all points), pooled with the statistics' weights (mean) and over valid points (max) into the
    trunk's input; 0: the trunk sees the fixed pooled statistics only."""
    segments: bool = True
    """Crop points outside the candidate's image segment are down-weighted in its inputs
    (:func:`refiner.inputs.segment_weights`); False for checkpoints trained without segments."""
    tau_min_m: float = 0.001
    tau_max_m: float = 0.02


KINDS = ("waveletkan", "mlp", "transformer")


class PointAttention(nn.Module):
    """The transformer trunk: self-attention over the per-point features (padding masked), pooled by
    masked mean and max, then fused with the pooled statistics by an MLP; returns (B, width)."""

    def __init__(self, n_pooled: int, width: int, heads: int = 4, layers: int = 2):
        super().__init__()
        self.embed = nn.Linear(POINT_FEATURES, width)
        layer = nn.TransformerEncoderLayer(width, heads, dim_feedforward=2 * width, dropout=0.0, batch_first=True,
                                           norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.fuse = nn.Sequential(nn.Linear(2 * width + n_pooled, 2 * width), nn.SiLU(), nn.LayerNorm(2 * width),
                                  nn.Linear(2 * width, width), nn.SiLU(), nn.LayerNorm(width))

    def forward(self, pooled: torch.Tensor, points: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        pad = ~valid
        pad[:, 0] &= valid.any(dim=1)  # an empty crop attends to its first (zero) token, not to nothing (NaN)
        h = self.encoder(self.embed(points), src_key_padding_mask=pad)
        m = valid[..., None].to(h.dtype)
        mean = (h * m).sum(1) / m.sum(1).clamp_min(1.0)
        peak = h.masked_fill(~valid[..., None], -1e4).max(1).values
        return self.fuse(torch.cat([mean, peak, pooled], dim=1))


class RefinerNet(nn.Module):
    """Candidate refiner; ``forward`` returns (xi (B, 6), confidence (B,)), and :meth:`features` /
    :meth:`head` are its two halves (timed separately by the benchmark)."""

    def __init__(self, cfg: NetConfig = NetConfig()):
        super().__init__()
        self.cfg = cfg
        n_in = POOLED_FEATURES + CONTEXT_FEATURES
        self.point_kan = None
        if cfg.kind == "waveletkan" and cfg.point_width:
            p = cfg.point_width
            self.point_kan = nn.Sequential(
                ResidualNorm(WaveletKANLayer(POINT_FEATURES, p, cfg.atoms, wavelet=cfg.wavelet), p),
                ResidualNorm(WaveletKANLayer(p, p, cfg.atoms, wavelet=cfg.wavelet), p))
            n_in += 2 * p
        self.norm_in = nn.BatchNorm1d(n_in, affine=False)  # fixed standardisation at inference; keeps magnitudes
        w = cfg.width
        if cfg.kind == "waveletkan":
            self.trunk = nn.Sequential(
                ResidualNorm(WaveletKANLayer(n_in, w, cfg.atoms, wavelet=cfg.wavelet), w),
                ResidualNorm(WaveletKANLayer(w, w, cfg.atoms, wavelet=cfg.wavelet), w))
        elif cfg.kind == "transformer":
            self.trunk = PointAttention(n_in, w)
        elif cfg.kind == "mlp":
            self.trunk = nn.Sequential(nn.Linear(n_in, 2 * w), nn.SiLU(), nn.LayerNorm(2 * w),
                                       nn.Linear(2 * w, 2 * w), nn.SiLU(), nn.LayerNorm(2 * w))
            w = 2 * w
        else:
            raise ValueError(f"unknown network kind {cfg.kind!r}; use one of {', '.join(KINDS)}")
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

    def features(self, inputs: CandidateInputs, context: torch.Tensor) -> dict:
        """Per-point (B, K, POINT_FEATURES) and pooled (B, POOLED_FEATURES) features, and the context."""
        c = self.cfg
        hard = not c.soft_corr
        f, corr = point_features(inputs, self.tau_m, hard)
        w = pooling_weights(inputs, corr, self.tau_m, c.soft_corr)
        pooled = pooled_features(inputs, self.tau_m, hard=hard, point_f=(f, corr), weights=w)
        return {"points": f, "valid": inputs.valid, "pooled": pooled, "radius_m": inputs.radius_m, "weights": w,
                "context": context if c.context else torch.zeros_like(context)}

    def swap_statistics(self, inputs: CandidateInputs) -> tuple[torch.Tensor, torch.Tensor]:
        """(trimmed |residual| (B,), model coverage (B,)) as in :meth:`features`' pooled vector, alone."""
        c = self.cfg
        return swap_statistics(inputs, self.tau_m, not c.soft_corr, c.soft_corr)

    def pooled_embedding(self, feats: dict) -> torch.Tensor:
        """(B, 2 * point_width): the per-point WaveletKAN embedding, weighted mean and max over valid points."""
        f, valid, w = feats["points"], feats["valid"], feats["weights"]
        B, K, _ = f.shape
        h = self.point_kan(f.reshape(B * K, -1)).reshape(B, K, -1)
        mean = weighted_mean(h, w)
        peak = h.masked_fill(~valid[..., None], -1e4).max(1).values
        return torch.cat([mean, torch.where(valid.any(1, keepdim=True), peak, torch.zeros_like(peak))], dim=1)

    def head(self, feats: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """(xi (B, 6), confidence (B,)) from :meth:`features`."""
        pooled, ctx = feats["pooled"], feats["context"]
        extra = [self.pooled_embedding(feats)] if self.point_kan is not None else []
        x = self.norm_in(torch.cat([pooled, *extra, ctx], dim=1))
        z = self.trunk(x, feats["points"], feats["valid"]) if self.cfg.kind == "transformer" else self.trunk(x)
        corr_stats = pooled[:, -30:-18]  # trimmed residuals, percentiles, support, confidence, coverage
        g_logits = self.gate(torch.cat([ctx, corr_stats], dim=1)) if self.cfg.gate else torch.full_like(z[:, :6], 30.0)
        raw = self.residual(z)
        # translation is predicted in units of the part radius, like the features (the Gauss-Newton
        # step among them), so the same output means the same relative shift for every part size
        raw_t = raw[:, :3] * feats["radius_m"][:, None] / XI_MAX[0]
        xi = bounded_residual(torch.cat([raw_t, raw[:, 3:]], dim=1), g_logits)
        return xi, torch.sigmoid(self.confidence(z))[:, 0]

    def forward(self, inputs: CandidateInputs, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.head(self.features(inputs, context))
