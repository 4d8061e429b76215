"""The picking and campaign commands: pick, run, compare, report, export, demo."""
from __future__ import annotations

import json
import time
from pathlib import Path

from scenarios.cli_common import UsageError
from scenarios.cli_common import progress_bar as _progress


def _pick_line(r) -> str:
    stages = " ".join(f"{k} {v * 1000:.0f}" for k, v in r.seconds.items())
    return (f"pick {r.pick_index:2d}  {r.part:16s} {r.zone:11s} {r.tool:7s} te {r.te_mm:6.1f} mm re {r.re_deg:5.1f} deg  "
            f"{'success' if r.success else 'failure':7s} {r.cause or '-':18s} ms: {stages}")


def cmd_pick(args) -> int:
    from scenarios.live_refiner import pick_refiner
    from scenarios.pick_images import write_pick_image
    from scenarios.pick_session import TOOLS, pick_scene
    from scenarios.spec import load_scenario

    if args.tool not in TOOLS:
        raise UsageError(f"unknown tool {args.tool!r}; available: {', '.join(TOOLS)}")
    s = load_scenario(args.scenario)
    refiner = pick_refiner(args.refiner, args.checkpoint)
    out = Path(args.out) if args.out else None
    K = None

    def on_pick(rec, plan, pictures):
        print(_pick_line(rec), flush=True)
        if out is not None and plan is not None and pictures is not None:
            rgb, T0, Tr, model = pictures
            write_pick_image(out / f"pick_{rec.pick_index:02d}.png", rgb, K, T0, Tr, model.points_m, plan.grasp.T_part_tcp,
                             f"{rec.part} {rec.tool}: {'success' if rec.success else rec.cause}")

    from scenarios.scene import camera_setup, bin_spec

    K = camera_setup(s, bin_spec(s))[0].K
    t0 = time.perf_counter()
    record = pick_scene(s, args.seed, refiner, args.tool, args.max_picks, on_pick, keep_images=out is not None)
    picks = record["picks"]
    ok = sum(p["success"] for p in picks)
    print(f"{s.name} seed {args.seed} refiner {refiner.name}: {ok}/{len(picks)} picks succeeded, "
          f"{record['shakes']} bin shakes, {time.perf_counter() - t0:.0f} s")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "pick_record.json").write_text(json.dumps(record, indent=1))
        print(f"  {out / 'pick_record.json'}")
    return 0


def _campaign(args, refiners: list[str]) -> int:
    from scenarios.campaign import CampaignSpec, run_campaign, summary_rows
    from scenarios.pick_session import TOOLS

    if args.tool not in TOOLS:
        raise UsageError(f"unknown tool {args.tool!r}; available: {', '.join(TOOLS)}")
    spec = CampaignSpec(args.scenario, tuple(refiners), args.scenes, args.seed, args.tool, args.max_picks)
    bar = _progress(args.scenes * len(refiners), "scene")
    store = run_campaign(spec, Path(args.out), workers=args.workers, progress=bar,
                         backend=getattr(args, "backend", "local"), ray_address=getattr(args, "ray_address", None))
    bar.close()
    picks = store.picks()
    store.close()
    rows = summary_rows(picks)
    print(f"{'refiner':24s} {'scenes':>6s} {'picks':>6s} {'success':>8s} {'te mm':>7s} {'re deg':>7s}  failure causes")
    for r in rows:
        print(f"{r['refiner']:24s} {r['scenes']:6d} {r['picks']:6d} {r['success']:8.1%} {r['te_mm_median']:7.2f} "
              f"{r['re_deg_median']:7.2f}  {r['causes']}")
    if len(rows) > 1:
        from reports.paired import paired_comparison, paired_lines

        print("\n".join(paired_lines(paired_comparison(picks))))
    print(f"  {Path(args.out) / 'campaign.sqlite'}")
    return 0


def cmd_run(args) -> int:
    return _campaign(args, [args.refiner])


def cmd_compare(args) -> int:
    refiners = [r.strip() for r in args.refiners.split(",") if r.strip()]
    if len(set(refiners)) != len(refiners) or not refiners:
        raise UsageError(f"--refiners needs distinct names, got {args.refiners!r}")
    return _campaign(args, refiners)


def cmd_export(args) -> int:
    from scenarios.export import export_store

    for path in export_store(Path(args.dir), args.format):
        print(path)
    return 0


DEMO_REFINERS = ("none", "icp", "mlp", "waveletkan", "waveletkan+icp")
"""The demo's comparison (issue 6): the coarse poses, ICP, a learned baseline, the paper's model
alone and followed by ICP; ``oracle`` and ``transformer`` are left to ``binpick compare`` to keep it short."""


def cmd_demo(args) -> int:
    from reports.report import build_report
    from scenarios.live_refiner import available_refiners

    refiners = [r for r in DEMO_REFINERS if r in available_refiners()]
    print(f"demo: comparing {', '.join(refiners)} on {args.scenes} scenes of '{args.scenario}' ({args.workers} workers)")
    args.refiners = ",".join(refiners)
    args.tool, args.max_picks = "auto", None
    _campaign(args, refiners)
    print(build_report(Path(args.out)))
    return 0


def cmd_report(args) -> int:
    from reports.report import build_report

    index = build_report(Path(args.dir))
    print(index)
    return 0
