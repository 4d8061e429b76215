"""Learned refiners by name: the network configuration each name stands for.

``waveletkan`` is the paper's model; the six ``waveletkan-no-*`` / ``-compact`` names are the
ablations of its Fig. 5(a); ``waveletkan-points`` extends it with a per-point WaveletKAN embedding
pooled into the trunk's input (:attr:`refiner.networks.NetConfig.point_width`); ``mlp`` is an MLP
trunk on the same features and ``transformer`` attends over the per-point features (both with the
same gate and bounded head). ``NAME+icp`` is learned
refiner NAME followed by the ICP baseline from its refined poses (see :data:`POLISHED`).
"""
from __future__ import annotations

import dataclasses

from refiner.networks import NetConfig

LEARNED: dict[str, NetConfig] = {
    "waveletkan": NetConfig(),
    "waveletkan-no-wavelet": NetConfig(wavelet=False),
    "waveletkan-no-gate": NetConfig(gate=False),
    "waveletkan-no-soft-corr": NetConfig(soft_corr=False),
    "waveletkan-no-scale-reg": NetConfig(scale_reg=False),
    "waveletkan-no-context": NetConfig(context=False),
    "waveletkan-compact": NetConfig(width=24),
    "waveletkan-points": NetConfig(point_width=80),
    "mlp": NetConfig(kind="mlp"),
    "transformer": NetConfig(kind="transformer"),
}


ICP_POLISH = "+icp"
POLISHED: tuple[str, ...] = tuple(name + ICP_POLISH for name in LEARNED)
"""Every learned refiner followed by the ICP baseline (:mod:`refiner.icp`), started from the learned
refiner's poses; the confidence is ICP's (its inlier share and residual). The learned correction
brings candidates into ICP's basin, and ICP's converged fits are the most accurate poses of any
refiner here (see the README's "Refiners")."""


def learned_base(name: str) -> str | None:
    """The learned refiner a name stands on: NAME for ``NAME`` and ``NAME+icp``; None for others."""
    base = name[: -len(ICP_POLISH)] if name.endswith(ICP_POLISH) else name
    return base if base in LEARNED else None


class UnknownRefiner(KeyError):
    """A refiner name that is not registered; lists the valid names."""

    def __init__(self, name: str, available=None):
        super().__init__(f"unknown refiner {name!r}; available: {', '.join(available or LEARNED)}")

    def __str__(self) -> str:
        return self.args[0]


def net_config(name: str) -> NetConfig:
    """The network configuration registered as ``name``."""
    if name not in LEARNED:
        raise UnknownRefiner(name)
    return dataclasses.replace(LEARNED[name])
