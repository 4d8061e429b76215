"""The ``binpick`` command line: a thin layer over library calls.

Heavy imports (pybullet, torch, trimesh) happen inside the commands, so ``binpick --help`` is fast.
Errors in user input exit with code 2 and a one-line message, never a traceback.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from scenarios.cli_common import UsageError, count_value, seed_value
from scenarios.cli_common import progress_bar as _progress
from scenarios.cli_picking import cmd_compare, cmd_demo, cmd_export, cmd_pick, cmd_report, cmd_run
from scenarios.memory_allocator import keep_freed_blocks

log = logging.getLogger("binpick")


# -- commands --------------------------------------------------------------------------------------
def cmd_scenarios(args) -> int:
    from scenarios.spec import load_scenario, scenario_files

    if args.action == "keys":
        from scenarios.spec import scenario_keys, toml_value

        for key, default, allowed, doc in scenario_keys():
            print(f"{key:38s} {toml_value(default):14s} {allowed:20s} {doc}")
        return 0
    if args.action == "check":
        if not args.file:
            raise UsageError("binpick scenarios check needs a FILE")
        s = load_scenario(args.file)
        print(f"{args.file}: ok ({s.name}: {', '.join(s.expanded_mix())})")
        return 0
    files = scenario_files()
    width = max(map(len, files), default=0)
    for name, path in files.items():
        print(f"{name:{width}s}  {load_scenario(str(path)).description}")
    return 0


def cmd_parts(args) -> int:
    from cell.part_catalog import PART_NAMES, get_part

    for n in PART_NAMES:
        m = get_part(n)
        sym = ("continuous " if m.symmetries_continuous else "") + f"{len(m.symmetries_discrete) + 1}-fold"
        print(f"{n:16s} {m.family:9s} {m.material:9s} {m.mass_kg * 1000:6.1f} g  diameter {m.diameter_m * 1000:5.1f} mm"
              f"  symmetry {sym}{'  HELD-OUT' if m.held_out else ''}")
    return 0


def cmd_scene(args) -> int:
    from scenarios.scene import build_scene
    from scenarios.scene_images import write_scene_images
    from scenarios.spec import load_scenario

    s = load_scenario(args.scenario)
    t0 = time.perf_counter()
    with build_scene(s, args.seed) as scene:
        files = write_scene_images(scene, Path(args.out))
        print(f"scene {s.name} seed {args.seed}: {len(scene.pile.parts)} parts, {len(scene.pile.escaped)} escaped, "
              f"occupancy {scene.pile.occupancy * 100:.0f} %, {time.perf_counter() - t0:.1f} s")
    for f in files:
        print(f"  {f}")
    return 0


def cmd_export_bop(args) -> int:
    from scenarios.bop_export import write_models, write_scene
    from scenarios.scene import build_scene
    from scenarios.seeds import scene_seed
    from scenarios.spec import load_scenario

    s = load_scenario(args.scenario)
    out = Path(args.out)
    write_models(out)
    progress = _progress(args.scenes, "scenes")
    for k in range(args.scenes):
        with build_scene(s, scene_seed(args.seed, k)) as scene:
            write_scene(scene, out, k, clean=args.clean)
        progress.update(1)
    progress.close()
    print(f"wrote {args.scenes} scenes of {s.name} to {out}")
    return 0


def _print_summary(summary: dict, as_json: bool) -> None:
    from scenarios.pose_errors import format_summary

    print(json.dumps(summary, indent=1) if as_json else format_summary(summary))


def _score(dataset: Path, estimates, models: dict) -> dict:
    from scenarios.pose_errors import dataset_summary

    return dataset_summary(dataset, estimates, models)


def cmd_propose(args) -> int:
    from perception.object_model import load_bop_models
    from perception.proposals import get_source
    from scenarios.bop_read import scene_dirs
    from scenarios.propose import propose_dataset

    dataset = Path(args.dataset)
    get_source(args.source)  # an unknown source fails before any work
    models = load_bop_models(dataset)
    progress = _progress(len(scene_dirs(dataset)), "scenes")
    out, estimates = propose_dataset(dataset, args.source, seed=args.seed, progress=progress, models=models)
    progress.close()
    summary = _score(dataset, estimates, models)
    summary["file"] = str(out)
    _print_summary(summary, args.json)
    if not args.json:
        print(f"wrote {out}")
    return 0


def cmd_errors(args) -> int:
    from perception.object_model import load_bop_models
    from scenarios.bop_results import read_results

    dataset = Path(args.dataset)
    models = load_bop_models(dataset)
    estimates = read_results(Path(args.csv), models.keys())
    _print_summary(_score(dataset, estimates, models), args.json)
    return 0


def cmd_train(args) -> int:
    import torch

    from refiner.checkpoint import save_checkpoint
    from refiner.networks import RefinerNet
    from refiner.registry import net_config
    from refiner.training import train
    from scenarios.bop_read import scene_dirs
    from scenarios.training_data import cached_training_set, generated_dataset

    cfg = net_config(args.refiner)
    t_start = time.perf_counter()
    if args.data:
        datasets = [Path(d) for d in args.data.split(",")]
    else:
        progress = _progress(args.scenes, "simulated scenes")
        datasets = [generated_dataset(args.scenario, args.scenes, args.seed, progress=progress)]
        progress.close()
    t_data = time.perf_counter()
    n_scenes = sum(len(scene_dirs(d)) for d in datasets)
    progress = _progress(n_scenes, "scenes -> candidates")
    data, provenance = cached_training_set(datasets, seed=args.seed, progress=progress)
    progress.close()
    if provenance["candidates"] < 2:
        raise UsageError(f"{provenance['candidates']} training candidates from {n_scenes} scenes; training needs at least 2")
    t_train = time.perf_counter()
    train_seed = args.seed if args.train_seed is None else args.train_seed
    torch.manual_seed(train_seed)
    net = RefinerNet(cfg)
    progress = _progress(args.epochs, "epochs")
    history = train(net, data, epochs=args.epochs, seed=train_seed, progress=progress)
    progress.close()
    t_end = time.perf_counter()
    provenance.update(refiner=args.refiner, epochs=args.epochs, final_loss=history[-1], train_seed=train_seed,
                      scenario=None if args.data else args.scenario)
    digest = save_checkpoint(Path(args.out), net, provenance)
    print(f"trained {args.refiner} on {provenance['candidates']} candidates from {n_scenes} scenes; "
          f"final ADD-S {history[-1]['adds'] * 1000:.2f} mm; wrote {args.out} (sha256 {digest[:12]})")
    print(f"seconds: scenes {t_data - t_start:.0f} (0 when cached), candidates {t_train - t_data:.0f}, "
          f"training {t_end - t_train:.0f}")
    return 0


def cmd_refine(args) -> int:
    from perception.object_model import load_bop_models
    from scenarios.bop_results import read_results, write_results
    from scenarios.proposal_segments import read_segments
    from scenarios.refiner_jobs import checkpoint_refiner_name, dataset_refiner, refine_results

    dataset = Path(args.dataset)
    if not args.refiner and not args.checkpoint:
        raise UsageError("give --refiner NAME (none, icp, a learned refiner or NAME+icp) or --checkpoint FILE")
    refine, net, meta = dataset_refiner(args.refiner or "checkpoint", args.checkpoint, args.passes)
    name = args.refiner or checkpoint_refiner_name(meta, args.checkpoint)
    src = dataset / "proposals" / f"{args.proposals}.csv"
    models = load_bop_models(dataset)
    estimates = read_results(src, models.keys())
    refined, sidecar = refine_results(dataset, estimates, refine, models, read_segments(src, estimates))
    out = dataset / "refined" / f"{name}-{args.proposals}.csv"
    write_results(out, refined)
    out.with_suffix(".json").write_text(json.dumps({"checkpoint": str(args.checkpoint), "sha256": meta["sha256"],
                                                    "candidates": sidecar}, indent=1))
    summary = _score(dataset, refined, models)
    summary["file"] = str(out)
    _print_summary(summary, args.json)
    if not args.json:
        print(f"wrote {out} and {out.with_suffix('.json').name}")
    return 0


def cmd_bench(args) -> int:
    from scenarios.bench import bench_pick, bench_scene

    if args.what == "refine":
        from scenarios.bench_refine import bench_refine, parse_sweep

        if not args.dataset:
            raise UsageError("binpick bench refine needs a DATASET (binpick export-bop, then binpick propose)")
        try:
            sweep = parse_sweep(args.sweep) if args.sweep else None
        except ValueError as e:
            raise UsageError(str(e)) from None
        result = bench_refine(Path(args.dataset), args.proposals, args.refiners.split(","),
                              repeats=args.repeats or 10, sweep=sweep)
    elif args.what == "pick":
        result = bench_pick(args.scenario, picks=args.picks, seed=args.seed, refiner=args.refiner)
    elif args.what == "scene":
        result = bench_scene(args.scenario, repeats=args.repeats or 3, seed=args.seed)
    else:
        raise UsageError(f"unknown benchmark {args.what!r}; available: scene, pick, refine")
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        for k, v in result.items():
            print(f"{k:28s} {v}")
    return 0


# -- parser ----------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="binpick", description="Bin-picking cell simulator with end-to-end pick evaluation.")
    ap.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("scenarios", help="list the bundled scenarios, check a scenario file, or list the keys")
    p.add_argument("action", nargs="?", choices=["list", "check", "keys"], default="list")
    p.add_argument("file", nargs="?", help="scenario file for 'check'")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("parts", help="list the part catalog")
    p.set_defaults(func=cmd_parts)

    p = sub.add_parser("scene", help="build, settle and render one scene; write images and ground truth")
    p.add_argument("scenario", help="bundled scenario name or TOML file")
    p.add_argument("--seed", type=seed_value, default=0)
    p.add_argument("--out", default="out/scene")
    p.set_defaults(func=cmd_scene)

    p = sub.add_parser("export-bop", help="write scenes as a BOP-format dataset")
    p.add_argument("scenario")
    p.add_argument("--scenes", type=count_value, default=10)
    p.add_argument("--seed", type=seed_value, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--clean", action="store_true", help="store noise-free depth and RGB")
    p.set_defaults(func=cmd_export_bop)

    p = sub.add_parser("propose", help="coarse pose proposals for a BOP dataset; writes DATASET/proposals/SOURCE.csv")
    p.add_argument("dataset")
    p.add_argument("--source", default="detector", help="detector, template or perturbed")
    p.add_argument("--seed", type=seed_value, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_propose)

    p = sub.add_parser("errors", help="pose-error summary of a BOP results CSV against a dataset")
    p.add_argument("dataset")
    p.add_argument("csv")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_errors)

    p = sub.add_parser("train", help="train a learned refiner on simulated scenes; writes a checkpoint")
    p.add_argument("--refiner", default="waveletkan", help="waveletkan, waveletkan-no-*, waveletkan-compact, "
                                                            "waveletkan-points, mlp or transformer")
    p.add_argument("--scenes", type=count_value, default=150, help="simulated training scenes (cached; default 150)")
    p.add_argument("--scenario", default="training", help="the training scenario (seen parts only)")
    p.add_argument("--data", default=None, help="instead of --scenes: comma-separated BOP dataset folders")
    p.add_argument("--epochs", type=count_value, default=10)
    p.add_argument("--seed", type=seed_value, default=1000, help="scene generation and training seed")
    p.add_argument("--train-seed", type=seed_value, default=None,
                   help="seed of the initial weights and batch order only (default: --seed); the cached scenes "
                        "and candidates stay those of --seed, so a model's spread over training runs can be measured")
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("refine", help="refine a dataset's proposals with a checkpoint; writes DATASET/refined/")
    p.add_argument("dataset")
    p.add_argument("--proposals", default="detector", help="SOURCE of DATASET/proposals/SOURCE.csv")
    p.add_argument("--refiner", default=None, help="none, icp, a learned refiner (shipped weights), or NAME+icp "
                                                        "(ICP from NAME's poses)")
    p.add_argument("--checkpoint", default=None, help="weights for the learned refiner instead of the shipped ones")
    p.add_argument("--passes", type=count_value, default=1, help="learned refiners: refinement passes (default 1)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_refine)

    p = sub.add_parser("pick", help="pick one scene with a refiner; one line per pick, JSON record with --out")
    p.add_argument("scenario")
    p.add_argument("--seed", type=seed_value, default=0)
    p.add_argument("--refiner", default=None, help="none, oracle, icp, a learned refiner (see 'binpick train') or "
                   "NAME+icp (default: none, or the network of --checkpoint)")
    p.add_argument("--checkpoint", default=None, help="weights for a learned refiner (default: the shipped ones)")
    p.add_argument("--tool", default="auto", help="suction, jaw or auto")
    p.add_argument("--max-picks", type=count_value, default=None)
    p.add_argument("--out", default=None, help="folder for pick_record.json and pick images")
    p.set_defaults(func=cmd_pick)

    for name, helptext in (("run", "a pick campaign over N scenes with one refiner, stored in OUT/campaign.sqlite"),
                           ("compare", "the same scenes picked with several refiners (paired), one store")):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("scenario")
        if name == "run":
            p.add_argument("--refiner", default="none")
        else:
            p.add_argument("--refiners", required=True, help="comma-separated, e.g. none,oracle")
        p.add_argument("--scenes", type=count_value, default=10)
        p.add_argument("--seed", type=seed_value, default=0)
        p.add_argument("--out", required=True)
        p.add_argument("--workers", type=count_value, default=1)
        p.add_argument("--backend", default="local", help="local (process pool) or ray (pip install -e '.[ray]')")
        p.add_argument("--ray-address", default=None, help="an existing Ray cluster (default: start a local one)")
        p.add_argument("--tool", default="auto")
        p.add_argument("--max-picks", type=count_value, default=None, help="per scene")
        p.set_defaults(func=cmd_run if name == "run" else cmd_compare)

    p = sub.add_parser("demo", help="the main job on defaults: a short refiner comparison and its report")
    p.add_argument("--scenario", default="sparse")
    p.add_argument("--scenes", type=count_value, default=3)
    p.add_argument("--seed", type=seed_value, default=0)
    p.add_argument("--workers", type=count_value, default=2)
    p.add_argument("--out", default="out/demo")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("export", help="write a campaign store's tables as CSV (or Parquet with pyarrow)")
    p.add_argument("dir")
    p.add_argument("--format", default="csv", help="csv or parquet")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("report", help="build DIR/report/index.html, figures and summary.json from a campaign store")
    p.add_argument("dir")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("bench", help="benchmarks (JSON with --json)")
    p.add_argument("what", choices=["scene", "pick", "refine"])
    p.add_argument("dataset", nargs="?", default=None, help="bench refine: a BOP dataset with proposals")
    p.add_argument("--scenario", default="dense")
    p.add_argument("--repeats", type=count_value, default=None, help="repeated runs (default: scene 3, refine 10)")
    p.add_argument("--proposals", default="detector", help="bench refine: SOURCE of DATASET/proposals/SOURCE.csv")
    p.add_argument("--refiners", default="none,icp,mlp,transformer,waveletkan", help="bench refine: names")
    p.add_argument("--sweep", nargs="*", default=None, help="bench refine: atoms=1,2,4,6,8 width=32,48,64,80")
    p.add_argument("--picks", type=count_value, default=10, help="bench pick: picks to time")
    p.add_argument("--refiner", default="oracle", help="bench pick: refiner")
    p.add_argument("--seed", type=seed_value, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    keep_freed_blocks()
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except UsageError as e:
        print(f"binpick: error: {e}", file=sys.stderr)
        return 2
    except Exception as e:  # user-facing errors from the library layers
        from cell.part_catalog import UnknownPart
        from perception.object_model import ModelFileError
        from perception.proposals import UnknownSource
        from refiner.checkpoint import CheckpointError
        from refiner.registry import UnknownRefiner
        from scenarios.bop_read import DatasetError
        from scenarios.bop_results import ResultsError
        from scenarios.campaign import BackendError
        from scenarios.run_store import StoreError
        from scenarios.spec import ScenarioError

        if isinstance(e, (ScenarioError, UnknownPart, UnknownSource, UnknownRefiner, CheckpointError,
                          DatasetError, ResultsError, StoreError, BackendError, ModelFileError, FileNotFoundError)):
            print(f"binpick: error: {e}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
