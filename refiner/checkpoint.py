"""Refiner checkpoints: weights with their config, training provenance and a content hash.

A checkpoint is a torch file holding {"format", "config", "provenance", "state_dict", "sha256"}; the
hash covers the weights and config, so a truncated, edited or mismatched file is reported clearly.
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
from pathlib import Path

import torch

from refiner.networks import NetConfig, RefinerNet

FORMAT = "binpick-refiner-5"
"""Version of the network's inputs and layout; 2: normal-weighted correspondences over 256 camera-facing
model points; 3: observed normals from the bilateral-filtered depth, the Gauss-Newton feature on the
model's normals; 4: crop points outside the candidate's segment down-weighted (``NetConfig.segments``);
5: the same inputs, and the optional per-point WaveletKAN embedding (``NetConfig.point_width``).
A format-3 checkpoint loads with ``segments=False`` (the same inputs it was trained on) and formats
3 and 4 without the embedding; one of any other version was trained on other features and is refused."""
READABLE = {"binpick-refiner-3": {"segments": False, "point_width": 0}, "binpick-refiner-4": {"point_width": 0},
            FORMAT: {}}
"""The formats this version loads, with the config entries their configs predate."""
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
"""The shipped weights: ``WEIGHTS_DIR / NAME.pt`` for every learned refiner."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; names the file and the problem."""


def _digest(state_dict: dict, config: dict) -> str:
    h = hashlib.sha256(repr(sorted(config.items())).encode())
    for k in sorted(state_dict):
        h.update(k.encode())
        h.update(state_dict[k].detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def save_checkpoint(path: Path, net: RefinerNet, provenance: dict) -> str:
    """Write ``net`` atomically; returns its content hash."""
    cfg = dataclasses.asdict(net.cfg)
    sd = {k: v.detach().cpu() for k, v in net.state_dict().items()}
    digest = _digest(sd, cfg)
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "config": cfg, "provenance": provenance, "state_dict": sd, "sha256": digest}, buf)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(buf.getvalue())
    tmp.replace(path)
    return digest


def load_checkpoint(path: Path) -> tuple[RefinerNet, dict]:
    """(network in eval mode, the checkpoint's metadata); CheckpointError on any problem."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise CheckpointError(f"checkpoint {path} is not a readable torch file ({type(e).__name__}); "
                              f"re-train it with 'binpick train'") from None
    if not isinstance(blob, dict) or not str(blob.get("format", "")).startswith("binpick-refiner-"):
        raise CheckpointError(f"checkpoint {path} is not a binpick refiner checkpoint (format {FORMAT})")
    if blob["format"] not in READABLE:
        raise CheckpointError(f"checkpoint {path} has format {blob['format']}, made for other input features than "
                              f"this version's ({', '.join(READABLE)}); re-train it with 'binpick train'")
    try:
        cfg = NetConfig(**{**blob["config"], **READABLE[blob["format"]]})
    except TypeError as e:
        raise CheckpointError(f"checkpoint {path} has an incompatible config: {e}") from None
    if _digest(blob["state_dict"], blob["config"]) != blob["sha256"]:
        raise CheckpointError(f"checkpoint {path} fails its content hash: the file was altered or damaged")
    net = RefinerNet(cfg)
    try:
        net.load_state_dict(blob["state_dict"])
    except RuntimeError as e:
        raise CheckpointError(f"checkpoint {path} does not match the {cfg.kind} network: {str(e).splitlines()[0]}") from None
    net.eval()
    return net, {"format": blob["format"], "config": dataclasses.asdict(cfg), "provenance": blob["provenance"], "sha256": blob["sha256"]}


def shipped_weights(name: str) -> Path:
    """Path of the shipped checkpoint of learned refiner ``name`` (it may not exist)."""
    return WEIGHTS_DIR / f"{name}.pt"


def load_named(name: str, checkpoint: Path | None = None) -> tuple[RefinerNet, dict]:
    """The learned refiner ``name`` from ``checkpoint`` or its shipped weights; CheckpointError if absent."""
    path = Path(checkpoint) if checkpoint else shipped_weights(name)
    if not path.exists():
        raise CheckpointError(f"no weights for refiner {name!r} at {path}; train them with "
                              f"'binpick train --refiner {name} --out {path}' or pass --checkpoint")
    return load_checkpoint(path)
