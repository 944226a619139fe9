"""The evaluation report: Markdown tables shaped like the paper's Tables 3-5, and PNG plots against lambda."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dany.engine.evaluation.evaluate import ABLATIONS, BASELINES, LABELS, find_run

# (key, column header) of every metric, in table order; arrows say which way is better
COLUMNS = (
    ("mfid", "MFID ↓"),
    ("gen_div", "GenDiv ↑"),
    ("bas", "BAS ↑"),
    ("fid_k", "FID_k ↓"),
    ("fid_g", "FID_g ↓"),
    ("div_k", "Div_k"),
    ("div_g", "Div_g"),
    ("fid_cd", "FID_cd ↓"),
    ("div_cd", "Div_cd"),
    ("bed_s", "BED (s) ↓"),
    ("foot_sliding", "Foot slide"),
    ("aligned_error_mm", "Aligned err (mm) ↓"),
)
# The partner-quality table ("A partner that dances"): compare each with the real partner's row.
PARTNER_COLUMNS = (
    ("seam_ratio", "Seam ratio"),
    ("last_frame_ratio", "Last-frame ratio"),
    ("accel_p99", "Accel p99 (m/s²)"),
    ("pelvis_jolt", "Pelvis jolt p95 (m/s²)"),
    ("jump_p999_m", "Jump p99.9 (m)"),
    ("foot_sliding", "Foot slide"),
    ("steps_per_s", "Steps/s"),
    ("torso_overlap", "Torso overlap ↓"),
    ("min_gap_m", "Min gap (m)"),
    ("couple_distance", "Distance (statures)"),
    ("facing_deg", "Facing (°)"),
    ("bearing_deg", "Bearing (°)"),
    ("hands_held", "Hands held"),
)
LAMBDA_COLUMNS = (("mfid_lead", "FID lead half"), ("mfid_partner", "FID partner half"))
PLOTTED = ("mfid", "gen_div", "bas", "fid_k", "fid_g", "fid_cd", "bed_s", "foot_sliding", "aligned_error_mm")


def _fmt(value: float | None) -> str:
    if not _number(value):
        return "-"
    mag = abs(value)
    if mag >= 100:
        return f"{value:.1f}"
    if mag >= 1:
        return f"{value:.2f}"
    return f"{value:.3f}"


def _number(value: float | None) -> bool:
    """A metric that has a value (undefined ones are NaN in memory, null in metrics.json)."""
    return value is not None and not math.isnan(value)


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def _row(
    label: str, run: dict | None, columns: Sequence[tuple[str, str]], blank: Sequence[str] = ()
) -> list[str]:
    metrics = run["metrics"] if run else {}
    return [label] + ["-" if k in blank else _fmt(metrics.get(k)) for k, _ in columns]


def table3(results: dict) -> list[str]:
    """Methods at the table lambda (paper Table 3): baselines, DanY and the real partner for reference."""
    lam = results["settings"]["table_lambda"]
    rows = [
        _row(LABELS[m], r, COLUMNS)
        for m in (*BASELINES, "dany", "real_partner")
        if (r := find_run(results, m, lam))
    ]
    return [
        f"### Table 3: methods at lambda = {lam:g}",
        "",
        *_table(["Method", *(h for _, h in COLUMNS)], rows),
    ]


def partner_table(results: dict) -> list[str]:
    """Seams, smoothness and couple placement of each method at the table lambda, with the real partner."""
    lam = results["settings"]["table_lambda"]
    rows = [
        _row(LABELS[m], r, PARTNER_COLUMNS)
        for m in (*BASELINES, "dany", *ABLATIONS, "real_partner")
        if (r := find_run(results, m, lam))
    ]
    return [
        f"### Partner quality at lambda = {lam:g}",
        "",
        "Seam ratio: acceleration on a code unit's first frame over its median phase (real dancers ~1.1); "
        "last-frame ratio: its last frame over the median (~0: a frozen last frame). Steps/s: a foot "
        "coming down after it rose 7 cm (a shuffle is no step). Torso overlap: share "
        "of frames with torsos under 0.15 m apart; distance in the lead's statures; facing: median angle "
        "between the partner's heading and the direction to the lead; bearing: median angle between the lead's "
        "heading and the direction to the partner (0: in front of the lead, 90: at its side); hands held: share "
        "of frames with a partner hand within 0.15 m of the lead's opposite one. Closest to the "
        "real partner is best.",
        "",
        *_table(["Method", *(h for _, h in PARTNER_COLUMNS)], rows),
    ]


def table4(results: dict) -> list[str]:
    """The lambda study (paper Table 4): DanY at each lambda, with the lead (copied) as the lower bound."""
    lambdas = sorted({r["lambda"] for r in results["runs"] if r["method"] == "dany"})
    cols = (*COLUMNS[:3], *LAMBDA_COLUMNS, *COLUMNS[3:])
    rows = [_row(f"{lam:g}", find_run(results, "dany", lam), cols) for lam in lambdas]
    lower = find_run(results, "copy_lead", results["settings"]["table_lambda"])
    if lower:
        # The lower bound is the lead itself: MFID and its halves depend on the lambda mask, so none given.
        rows.append(
            _row(
                "Lower bound (lead)",
                lower,
                cols,
                blank=("mfid", "mfid_lead", "mfid_partner", "aligned_error_mm"),
            )
        )
    return ["### Table 4: DanY against lambda", "", *_table(["lambda", *(h for _, h in cols)], rows)]


def table5(results: dict) -> list[str]:
    """The ablation (paper Table 5) at the ablation lambda: w/o DMTD, w/o DPGD, full."""
    lam = results["settings"]["ablation_lambda"]
    rows = []
    for i, m in enumerate((*ABLATIONS, "dany"), start=1):
        run = find_run(results, m, lam)
        if run:
            rows.append([f"({i})", *_row(LABELS[m], run, COLUMNS)])
    return [
        f"### Table 5: ablation at lambda = {lam:g}",
        "",
        *_table(["", "Method", *(h for _, h in COLUMNS)], rows),
    ]


def settings_text(results: dict) -> list[str]:
    """What was evaluated and how: takes, frame rate, sigma, samples, sampler."""
    s = results["settings"]
    frames = ", ".join(f"{n} ({f} frames)" for n, f in s["frames"].items())
    c = s["controls"]
    lines = [
        f"Held-out takes: {frames}. {s.get('held_out_note', '')}".rstrip(),
        f"Frame rate {s['fps']:g} fps; Beat Align Score sigma {s['bas_sigma_frames']:g} frames "
        f"({1000 * s['bas_sigma_s']:.0f} ms; Bailando's 3 frames at 60 fps), motion-beat smoothing "
        f"{s['beat_smoothing_frames']:g} frames. Music: {s.get('music', 'from the takes')}.",
        f"Takes cut to {s['max_frames']} frames as Bailando cuts to 1200; ours are shorter than that. "
        + (
            f"FID_k/FID_g/Div/GenDiv use {s['segment_frames']}-frame windows every {s['segment_hop']} frames "
            f"({s['segment_frames'] / s['fps']:g} s), since a few whole takes give too few samples; "
            if s["segment_frames"]
            else "FID_k/FID_g/Div/GenDiv use one feature vector per whole take (few samples: rough); "
        )
        + "zero-spread real dimensions are scaled by the median std.",
        f"{s['samples']} seeds per stochastic method; metrics are means over seeds, GenDiv compares "
        "seeds, MFID pools them (each seed copies the lead under its own lambda phase; its halves weigh "
        "as their frames). "
        f"Sampler: alpha {c['alpha']:g}, chi {c['chi']:g}, {c['steps']} DMTD steps, {c['dpgd_steps']} DPGD "
        f"steps, strength {c['strength']:g}"
        + (
            "; each unit made a unit ahead from a guess of the lead (`--forecast`)."
            if s.get("forecast")
            else "."
        ),
        f"MFID on {s['mfid_feature']} frames (heading-normalised), its lead half against the lead as an "
        "aligned partner copies it; aligned error on aligned frames (NaN at lambda 0).",
    ]
    return [f"- {line}" for line in lines]


def music_table(results: dict) -> list[str]:
    """The music study: each method's beat alignment with the music, against the null and without music."""
    study = results.get("music")
    if not study:
        return []
    shifts = ", ".join(f"{f:g}" for f in study["null_shifts"])
    lines = [
        "### Dancing to the music",
        "",
        f"Music: {study['music']}. Beat Align Score of the partner's motion beats against the music's beats; "
        f"null: the same against the beats shifted by {shifts} of a beat; without music: the same partner "
        "(same seeds) generated with no music, against the same beats.",
        "",
    ]
    rows = [
        [
            r["label"],
            f"{r['lambda']:g}",
            _fmt(r["bas"]),
            _fmt(r["bas_null"]),
            _fmt(r["lift_over_null"]),
            _fmt(r.get("bas_without_music")),
            _fmt(r.get("lift_over_no_music")),
        ]
        for r in study["rows"]
    ]
    lines += _table(
        ["method", "lambda", "BAS", "BAS null", "lift over null", "BAS without music", "lift over no music"],
        rows,
    )
    t = study.get("tracker")
    if t:
        lines += [
            "",
            f"Streaming beat tracker (what a sound card gives) against librosa's offline beats over the "
            f"whole recording ({t['seconds']:.1f} s): precision {t['precision']:.2f}, recall "
            f"{t['recall']:.2f}, F1 {t['f1']:.2f} (+-70 ms)."
            + (
                f" Played {t['stepped']['rate']:g}x faster from its middle (librosa's beats moved with it): "
                f"F1 {t['stepped']['f1']:.2f}; {_heard(t['stepped'].get('tempo_heard_s'))}."
                if t.get("stepped")
                else ""
            ),
        ]
    return lines + [""]


def _heard(seconds: float | None) -> str:
    """How soon the tracked tempo heard a tempo step, in words."""
    from dany.engine.evaluation.musicality import HEARD_HOLD_S, HEARD_WITHIN

    near = f"within {HEARD_WITHIN:.0%} of the new one"
    if seconds is None:
        return f"its tempo never stayed {near} for {HEARD_HOLD_S:g} s"
    return f"its tempo {near} {seconds:.1f} s after the step (and for {HEARD_HOLD_S:g} s on)"


def tempo_table(results: dict) -> list[str]:
    """The tempo-following study: steps a second from the step, with and without it, and their ratio."""
    study = results.get("tempo")
    if not study:
        return []
    edges = study["edges_s"]
    bins = [f"{a:g} to {b:g}" for a, b in zip(edges[:-1], edges[1:], strict=True)]
    lines = [
        "### Following a change of tempo",
        "",
        f"Music: {study['music']}, {study['rate']:g}x faster from {' and from '.join(f'{c:g}' for c in study['changes'])} "
        f"of each lead ({', '.join(study['takes'])}, each danced forwards, backwards and forwards again), "
        f"stepped by {study['stepped_by']}; the lead {study['lead']}; "
        f"{study['seeds']} seeds. Each run is paired with the same partner (same lead, seed and clock) "
        "without the step. Steps (a foot down after it rose 7 cm) a second, pooled over the runs, in "
        "bins of seconds from the step; clock: room, the engine as `dany live` runs it; model, on the "
        "clock that follows the music's beats (`--follow-tempo`).",
        "",
    ]
    rows = []
    for r in study["rows"]:
        for what, key in (("no step", "control"), ("step", "step")):
            rows.append([f"{r['lambda']:g}", r["clock"], what, *(_fmt(v) for v in r[key])])
    lines += _table(["lambda", "clock", "music", *bins], rows)
    lines += [
        "",
        f"The stepped runs' steps over their pairs' (asked: {study['rate']:g}x): in the first "
        f"{study['follow_s']:g} s after the step, and from then on (90 % interval, the pairs resampled). "
        "At once: the pairs' own partners played "
        f"{study['rate']:g}x faster from the step (a partner that follows at once, the same motion), "
        "what the step count reads for the asked ratio; a partner that follows within "
        f"{study['follow_s']:g} s reads about that from then on.",
        "",
    ]
    rows = [
        [
            f"{r['lambda']:g}",
            r["clock"],
            str(r["runs"]),
            _fmt(r["before"]),
            _fmt(r["early"]),
            f"{_fmt(r['late'])} ({_fmt(r['late_lo'])}-{_fmt(r['late_hi'])})",
            f"{_fmt(r['at_once_early'])} / {_fmt(r['at_once_late'])}",
        ]
        for r in study["rows"]
    ]
    follow = study["follow_s"]
    lines += _table(
        [
            "lambda",
            "clock",
            "pairs",
            "before",
            f"0-{follow:g} s",
            f"from {follow:g} s",
            f"at once: 0-{follow:g} s / from {follow:g} s",
        ],
        rows,
    )
    return lines + [""]


def markdown(results: dict) -> str:
    """The whole report as Markdown."""
    parts = [
        "# dany evaluation",
        "",
        *settings_text(results),
        "",
        *table3(results),
        "",
        *partner_table(results),
        "",
        *[f"![{p}]({p})" for p in results.get("partner_plots", [])],
        "",
        *table4(results),
        "",
        *table5(results),
        "",
        *music_table(results),
        *tempo_table(results),
        *[f"![{p}]({p})" for p in results.get("tempo_plots", [])],
        "",
    ]
    if results.get("plots"):
        parts += ["### Plots against lambda", ""] + [f"![{p}]({p})" for p in results["plots"]] + [""]
    return "\n".join(parts)


def plot_lambda(results: dict, out_dir: str | Path) -> list[str]:
    """One PNG per metric against lambda, DanY and the baselines; returns the file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    names = []
    titles = dict(COLUMNS)
    for metric in PLOTTED:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for method in ("dany", *BASELINES, "real_partner"):
            runs = sorted((r for r in results["runs"] if r["method"] == method), key=lambda r: r["lambda"])
            pts = [(r["lambda"], r["metrics"][metric]) for r in runs if _number(r["metrics"][metric])]
            if len(pts) >= 1:
                style = "o-" if method == "dany" else ".--"
                ax.plot([p[0] for p in pts], [p[1] for p in pts], style, label=LABELS[method])
        values = [v for line in ax.get_lines() for v in line.get_ydata() if v > 0]
        if values and max(values) > 100 * min(values):  # a random baseline can sit orders of magnitude off
            ax.set_yscale("log")
        title = titles[metric]
        names.append(
            _save(fig, ax, "lambda", title, f"{title} against lambda", out_dir / f"lambda_{metric}.png")
        )
    return names


def plot_partner(results: dict, out_dir: str | Path) -> list[str]:
    """Partner-quality plots at the table lambda: acceleration per phase of the unit, torso distances."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    profiles = results.get("profiles") or {}
    if not profiles:
        return []
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lam = results["settings"].get("table_lambda", 0.5)
    order = [m for m in ("dany", *BASELINES, "real_partner") if m in profiles]
    names = []

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for method in order:
        a = profiles[method]["phase_acceleration"]
        if a:
            style = "o-" if method == "dany" else (".-" if method == "real_partner" else ".--")
            ax.plot(range(len(a)), a, style, label=LABELS[method])
    ax.axhline(1.0, color="grey", lw=0.5)
    names.append(
        _save(
            fig,
            ax,
            "frame within the unit (0 = first frame after a seam)",
            "acceleration / median phase",
            f"Acceleration per phase of the unit (lambda {lam:g})",
            out_dir / "seams.png",
        )
    )

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for method in order:
        bins = np.asarray(profiles[method]["torso_distance_bins"])
        share = profiles[method]["torso_distance_share"]
        centres = 0.5 * (bins[1:] + bins[:-1])
        style = "-" if method in ("dany", "real_partner") else "--"
        ax.plot(centres, share, style, label=LABELS[method], lw=2 if method == "dany" else 1)
    ax.axvline(0.15, color="red", lw=0.8, ls=":", label="overlap (0.15 m)")
    names.append(
        _save(
            fig,
            ax,
            "torso distance to the lead (m, horizontal)",
            "share of frames",
            f"Couple spacing (lambda {lam:g})",
            out_dir / "spacing.png",
        )
    )
    return names


def plot_tempo(results: dict, out_dir: str | Path) -> list[str]:
    """The tempo-following study's steps a second from the step, one panel per lambda."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    study = results.get("tempo")
    if not study:
        return []
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    edges = np.asarray(study["edges_s"])
    centres = 0.5 * (edges[1:] + edges[:-1])
    lambdas = sorted({r["lambda"] for r in study["rows"]})
    fig, axes = plt.subplots(1, len(lambdas), figsize=(5 * len(lambdas), 3.5), squeeze=False)
    for ax, lam in zip(axes[0], lambdas, strict=True):
        for r in (r for r in study["rows"] if r["lambda"] == lam):
            colour = "C0" if r["clock"] == "model" else "C1"
            control = np.asarray(r["control"], np.float64)
            ax.plot(
                centres,
                np.asarray(r["step"], np.float64),
                "o-",
                color=colour,
                label=f"step, {r['clock']} clock",
            )
            ax.plot(centres, control, ".:", color=colour, label=f"no step, {r['clock']} clock")
            after = centres > 0
            ax.plot(
                centres[after],
                control[after] * study["rate"],
                "--",
                color=colour,
                lw=0.8,
                label=f"asked ({study['rate']:g}x no step)",
            )
        ax.axvline(0.0, color="grey", lw=0.8)
        ax.axvline(study["follow_s"], color="red", lw=0.8, ls=":")
        ax.set_xlabel("seconds from the tempo step")
        ax.set_ylabel("steps a second")
        ax.set_title(f"Tempo {study['rate']:g}x, lambda {lam:g}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    path = out_dir / "tempo_following.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return [path.name]


def _save(fig, ax, xlabel: str, ylabel: str, title: str, path: Path) -> str:
    """Label, grid and legend a plot, write it as a PNG and close it; returns its file name."""
    import matplotlib.pyplot as plt

    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path.name
