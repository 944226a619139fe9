"""`dany bench`: the latency numbers a performer needs before going on stage."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dany.live.commands.common import check_at_least, check_out_file

TAKE = Path(__file__).resolve().parents[2] / "data" / "cmu_salsa" / "take_03.npz"


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="a short run (about a minute)")
    p.add_argument("--checkpoint", type=Path, help="model file (default: the shipped default model)")
    p.add_argument("--take", type=Path, default=TAKE, help="lead take to stream (default: CMU take 03)")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument(
        "--units",
        type=int,
        metavar="N",
        help="units timed per configuration, at least 1 (default 100; quick 15)",
    )
    p.add_argument("--no-e2e", action="store_true", help="skip the end-to-end loopback run")
    p.add_argument("--json", type=Path, help="write every figure to this JSON file")
    p.add_argument("--plot", type=Path, help="write the latency distributions to this PNG")
    p.add_argument(
        "--tables",
        type=Path,
        metavar="BENCH.json",
        help="measure nothing: print the README's tables from a --json file of an earlier run",
    )


def _table(rows) -> str:
    lines = [
        "| model | DMTD steps | guidance | units | median ms | p95 ms | p99 ms | share of unit | real time |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.config} | {r.steps} | {r.guidance} | {r.units} | {r.median_ms:.1f} | {r.p95_ms:.1f} "
            f"| {r.p99_ms:.1f} | {r.budget_share:.0%} | {'yes' if r.fits else 'no'} |"
        )
    return "\n".join(lines)


def _rows_table(rows: list[dict], key: str, heading: str) -> str:
    """Troupe or draft rows (`key`: the column that varies, headed `heading`) as a markdown table."""
    lines = [f"| {heading} | units | median ms | p99 ms | share of unit (p99) |", "|---|---|---|---|---|"]
    for r in rows:
        share = r["p99_ms"] / r["unit_ms"]
        lines.append(f"| {r[key]} | {r['units']} | {r['median_ms']:.1f} | {r['p99_ms']:.1f} | {share:.0%} |")
    return "\n".join(lines)


def _troupe_table(rows: list[dict]) -> str:
    return _rows_table(rows, "partners", "partners")


def _draft_table(rows: list[dict]) -> str:
    return _rows_table(rows, "candidates", "drafts per own unit")


def readme_tables(result: dict) -> str:
    """The README's latency tables from a `dany bench --json` result."""
    env = result["environment"]
    compute = {(r["config"], r["steps"], r["guidance"]): r for r in result["compute"]}
    lines = [
        f"`dany bench{' --quick' if result['quick'] else ''} --threads {env['threads']}`, {env['date']}, "
        f"{env['cpu']}, {env['device']}, torch {env['torch']}; units made "
        f"{'a unit ahead (forecast)' if result.get('forecast') else 'lagged'}",
        "",
        "| default model, DMTD steps (+2 DPGD) | guidance in one pass (distilled): median, p99 (share of "
        "unit) | guidance from the variants, batched | no guidance |",
        "|---|---|---|---|",
    ]

    def cell(r: dict | None) -> str:
        if r is None:
            return ""
        return f"{r['median_ms']:.1f} ms, p99 {r['p99_ms']:.1f} ({r['p99_ms'] / r['unit_ms']:.0%})"

    for config, steps in dict.fromkeys((c, s) for c, s, _ in compute):
        if config != "default":
            continue
        none = compute.get((config, steps, "none"))
        live = " (live default)" if steps == 4 else ""
        lines.append(
            f"| {steps}{live} | {cell(compute.get((config, steps, 'one-pass')))} "
            f"| {cell(compute.get((config, steps, 'batched')))} "
            f"| {'' if none is None else format(none['median_ms'], '.1f') + ' ms'} |"
        )
    if result.get("troupe"):
        lines += ["", _troupe_table(result["troupe"])]
    if result.get("drafts"):
        lines += ["", _draft_table(result["drafts"])]
    off = result["offline"]
    lines += [
        "",
        f"Offline: one partner {off['realtime_factor']:.1f}x real time; {off['batch']} solos batched "
        f"(as `dany evaluate` runs seeds and lambdas) {off['batch_realtime_factor']:.1f}x (partner seconds "
        "per second).",
    ]
    paper = result.get("paper_configuration")
    if paper:
        lines.append(
            f"The paper's configuration: {paper['median_ms'] / 1000:.1f} s per unit, "
            f"{paper['speedup_of_default_live']:.0f}x the live default."
        )
    for key, name in (
        ("end_to_end", "lagged (`--no-forecast`)"),
        ("end_to_end_forecast", "forecast (the default)"),
    ):
        e2e = result.get(key)
        if e2e:
            lines.append(
                f"End to end, {name}: latency median {e2e['latency_abs_median_ms']:.0f} ms, p99 "
                f"{e2e['latency_abs_p99_ms']:.0f} ms; pacing jitter p99 {e2e['pacing_jitter_p99_abs_ms']:.1f} ms; "
                f"frames in order: {e2e['in_order']}."
            )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.tables is not None:
        return _print_tables(args.tables)
    check_at_least(args.threads, 1, "--threads")
    check_at_least(args.units, 1, "--units")
    for option, path in (("--json", args.json), ("--plot", args.plot)):
        if path is not None:
            check_out_file(path, option)
    import numpy as np
    import torch
    from tqdm import tqdm

    from dany.engine.model.danymodel import DEFAULT_MODEL, PAPER_CONFIG, DanyModel
    from dany.engine.motion.files import read_npz
    from dany.engine.music.takemusic import features_for
    from dany.engine.runtime.bench import (
        UnitTimer,
        compute_rows,
        draft_rows,
        environment,
        live_guidance,
        realtime_factor,
        troupe_rows,
    )
    from dany.engine.runtime.controls import PAPER_CONTROLS, Controls
    from dany.engine.runtime.device import resolve_device
    from dany.live.commands.generate import FORECAST
    from dany.live.e2e import end_to_end

    resolve_device(args.device)
    torch.set_num_threads(args.threads)
    quick = args.quick
    units = args.units if args.units is not None else (15 if quick else 100)
    take = read_npz(args.take, 30.0)
    model = DanyModel.load(args.checkpoint)
    if abs(model.cfg.fps - take.fps) > 1e-6:
        take = read_npz(args.take, model.cfg.fps)
    music = features_for(take)
    env = environment(args.device)
    print(f"dany bench on {env['cpu']}, {env['device']}, torch {env['torch']}, {env['threads']} thread(s)")

    steps = (1, 4, 10) if quick else (1, 2, 4, 10, 50)
    guidance = ("one-pass", "batched", "none") if quick else ("one-pass", "batched", "sequential", "none")
    models = {"default": (model, Controls())}
    if not quick:
        paper_size = DanyModel(PAPER_CONFIG, model.placement).eval()  # untrained: timing only
        paper_size.music_mean.copy_(model.music_mean)
        paper_size.music_std.copy_(model.music_std)
        models["paper-size"] = (paper_size, Controls())
    sizes = (1, 4) if quick else (1, 2, 4, 8)
    drafts = (1, 4) if quick else (1, 2, 4, 8)
    bar = tqdm(
        desc="timing",
        total=len(models) * len(steps) * len(guidance) + len(sizes) + len(drafts) + 1,
        leave=False,
    )

    def tick(label: str) -> None:
        bar.set_postfix_str(label)
        bar.update(1)

    timing = {
        "units": units,
        "warmup": 3,
        "max_seconds": 8 if quick else 30,
        "device": args.device,
        "forecast": FORECAST,  # as `dany live` runs by default
        "progress": tick,
    }
    # The default model's guidance modes are timed in turns (their ratios are the point); the
    # paper-size rows, seconds a unit, one after another.
    rows = compute_rows({"default": models.pop("default")}, steps, guidance, take.lead, music, **timing)
    rows += compute_rows(models, steps, guidance, take.lead, music, rounds=1, **timing)
    troupe = troupe_rows(model, sizes, take.lead, music, **timing)
    draft = draft_rows(model, drafts, take.lead, music, **timing)
    # The paper's own configuration, streamed the same way: DPGD 10 + DMTD 50 steps, four
    # passes per step, 256-frame (32-unit) windows, paper-size networks.
    paper_model = (
        models["paper-size"][0] if "paper-size" in models else DanyModel(PAPER_CONFIG, model.placement)
    )
    tick("paper configuration")
    paper_times = UnitTimer(paper_model, take.lead, music, device=args.device, forecast=FORECAST).measure(
        PAPER_CONTROLS, units=min(units, 1 if quick else 20), warmup=0 if quick else 1, max_seconds=120
    )
    bar.close()
    live_mode = live_guidance(model)
    live_default = next(r for r in rows if r.config == "default" and r.steps == 4 and r.guidance == live_mode)
    paper = {
        "units": len(paper_times),
        "median_ms": float(np.median(paper_times)),
        "p99_ms": float(np.percentile(paper_times, 99)),
        "window_frames": PAPER_CONFIG.window_units * PAPER_CONFIG.unit_frames,
        "speedup_of_default_live": float(np.median(paper_times) / live_default.median_ms),
    }
    rtf = realtime_factor(
        model, take.lead, music, Controls(), runs=1 if quick else 3, device=args.device, forecast=FORECAST
    )

    print(_table(rows))
    print("\n" + _troupe_table([r.as_dict() for r in troupe]))
    print("\n" + _draft_table([r.as_dict() for r in draft]))
    print(
        f"\npaper configuration (DPGD 10 + DMTD 50 steps, 4 passes, {paper['window_frames']}-frame window, "
        f"paper-size networks): median {paper['median_ms']:.0f} ms per unit over {paper['units']} units; "
        f"the default live configuration (4 steps, {live_mode}) is {paper['speedup_of_default_live']:.0f}x faster"
    )
    print(
        f"offline generation: {rtf['realtime_factor']:.1f}x real time "
        f"({rtf['seconds_per_minute']:.1f} s per minute of motion, median of {rtf['runs']}); "
        f"{rtf['batch']} solos batched: {rtf['batch_realtime_factor']:.1f}x (partner seconds per second)"
    )
    runs = {}
    if not args.no_e2e:
        live_args = ["--checkpoint", str(args.checkpoint or DEFAULT_MODEL), "--threads", str(args.threads)]
        for key, mode, flag in (
            ("end_to_end", "lagged", "--no-forecast"),
            ("end_to_end_forecast", "forecast (the default)", "--forecast"),
        ):
            e2e = runs[key] = end_to_end(
                args.take,
                seconds=4 if quick else 20,
                rate=60.0,
                live_args=[*live_args, flag],
                fps=model.cfg.fps,
            )
            placed = e2e.get("forecast_placed_in_time")
            print(
                f"end to end, {mode} (replay -> live -> here, loopback, lead at 60 Hz): latency median "
                f"{e2e['latency_median_ms']:.0f} ms (either way: median {e2e['latency_abs_median_ms']:.0f} ms, "
                f"p99 {e2e['latency_abs_p99_ms']:.0f} ms); pacing jitter median "
                f"{e2e['pacing_jitter_median_abs_ms']:.1f} ms, p99 {e2e['pacing_jitter_p99_abs_ms']:.1f} ms; "
                f"{e2e['partner_frames']} frames in order: {e2e['in_order']}; dany live peak memory "
                f"{e2e['live_peak_rss_mb'] or float('nan'):.0f} MB"
                + (
                    f"; placed against the lead frame of their instant: {100 * placed:.0f} %"
                    if placed
                    else ""
                )
            )
    print(
        "warm-up excluded: the window filled first, then 3 untimed units per configuration (for the "
        "paper configuration 1, none with --quick); 16 frames end to end"
    )
    result = {
        "environment": env,
        "quick": quick,
        "forecast": FORECAST,  # every unit timed as `dany live` makes it: a unit ahead
        "compute": [r.as_dict() for r in rows],
        "troupe": [r.as_dict() for r in troupe],
        "drafts": [r.as_dict() for r in draft],
        "paper_configuration": paper,
        "offline": rtf,
        "end_to_end": runs.get("end_to_end"),
        "end_to_end_forecast": runs.get("end_to_end_forecast"),
    }
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    if args.plot:
        _plot(rows, paper_times, runs, args.plot, 1000 * model.cfg.unit_frames / model.cfg.fps)
    return 0


def _plot(rows, paper_times, runs: dict, path: Path, unit_ms: float) -> None:
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [r for r in rows if r.guidance in ("one-pass", "batched")]
    data = [list(r.samples_ms) for r in shown] + [paper_times]
    labels = [f"{r.config}\n{r.steps} st\n{r.guidance}" for r in shown] + ["paper\nconfig"]
    for key, label in (("end_to_end", "end to end\nlagged"), ("end_to_end_forecast", "end to end\nforecast")):
        if runs.get(key):  # either way: a forecast frame may go out before its lead frame
            data.append(np.abs(runs[key]["latency_samples_ms"]))
            labels.append(label)
    fig, ax = plt.subplots(figsize=(0.9 * len(data) + 2, 4))
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("ms: compute per unit, end to end |latency|")
    ax.axhline(unit_ms, color="r", lw=0.8, ls="--", label="unit duration (real-time budget)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _print_tables(path: Path) -> int:
    import json

    from dany.engine.errors import UserError

    try:
        result = json.loads(path.read_text())
        print(readme_tables(result))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UserError(f"--tables {path}: not a `dany bench --json` result ({exc})") from exc
    return 0
