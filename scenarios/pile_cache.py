"""Settled piles cached on disk, so a scene's 5-30 s of drop-and-settle physics runs once per seed.

A scene is always built by spawning the parts at rest at their settled poses in a fresh World,
whether the poses were just simulated or read from the cache, so a cached and an uncached build
are the same scene. The cache key covers everything the pile depends on: the scenario's bin and
parts sections, the seed, the settle parameters, the part models' content, the source of the
``cell`` package and the PyBullet version; a stale or unreadable entry is simulated again.
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import json
import logging
from functools import lru_cache

import numpy as np

from cell.bin import BinSpec, spawn_bin
from cell.cache import cache_dir, write_text_atomic
from cell.clutter import Pile, SettleParams, pile_from_json, pile_to_json, rest_after_respawn, spawn_pile
from cell.part_catalog import get_part
from cell.world import World
from scenarios.code_version import source_hash
from scenarios.spec import Scenario

log = logging.getLogger(__name__)
VERSION = 1


@lru_cache(maxsize=1)
def _code_hash() -> str:
    return source_hash("cell", extra=importlib.metadata.version("pybullet").encode())


def pile_key(s: Scenario, seed: int, settle_params: SettleParams) -> str:
    """Content key of the pile of scenario ``s`` with ``seed`` (16 hex digits)."""
    blob = json.dumps([VERSION, _code_hash(), dataclasses.asdict(s.bin), dataclasses.asdict(s.parts), seed,
                       dataclasses.asdict(settle_params), [get_part(n).content_hash for n in s.expanded_mix()]],
                      default=str, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def settled_pile(s: Scenario, spec: BinSpec, seed: int, rng: np.random.Generator,
                 settle_params: SettleParams = SettleParams()) -> Pile:
    """The settled pile of ``s`` with ``seed`` (``rng`` drives the drop when it is not cached)."""
    # named by seed and content only: scenarios with the same bin and parts share their piles
    path = cache_dir("piles") / f"{seed}-{pile_key(s, seed, settle_params)}.json"
    if path.exists():
        try:
            return pile_from_json(json.loads(path.read_text()))
        except (OSError, ValueError, KeyError, TypeError) as e:
            log.warning("pile cache %s unreadable (%s); simulating the pile again", path, e)
    pile = simulate_pile(s, spec, rng, settle_params)
    write_text_atomic(path, json.dumps(pile_to_json(pile)))
    return pile


def simulate_pile(s: Scenario, spec: BinSpec, rng: np.random.Generator,
                  settle_params: SettleParams = SettleParams()) -> Pile:
    """Drop and settle the pile of ``s`` in a World of its own, then record it again until it stays
    at rest when spawned anew (:func:`cell.clutter.rest_after_respawn`); no cache."""
    with World() as world:
        spawn_bin(world, spec)
        p = s.parts
        pile = spawn_pile(world, spec, s.expanded_mix(), rng, count=p.count or None, fill_ratio=p.fill_ratio or None,
                          max_parts=p.max_parts, weights=list(p.weights) or None, settle_params=settle_params)
    return rest_after_respawn(spec, pile, settle_params)
