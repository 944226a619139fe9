"""The evaluation runner: methods and baselines at each lambda, scored with every metric, as a dict.

A *method* turns a held-out take into partner sequences (one per seed); each
(method, lambda) is scored per seed on the set of held-out takes and the scores
are averaged over seeds; GenDiv compares the seeds, and MFID pools them. Each seed
copies the lead under its own lambda phase (`lam.seed_phase`), so that a lambda's
aligned units are not the same moments of a take in every seed. The dict this returns is what
`dany evaluate` writes as metrics.json and what `engine.report` tabulates.

Definitions (all at the model frame rate, on whole takes cut to `max_frames`):

- FID_k, FID_g, Div_k, Div_g: Bailando's definitions (`engine.metrics.motion_features`,
  Fréchet distance, mean pairwise distance), generated vs the real partners, normalised
  by the real partners' stats. Bailando uses one 1200-frame sequence per piece; our
  takes are 10-20 s and few, so each take is cut into `segment_frames` windows every
  `segment_hop` frames (0: whole takes); zero-spread dimensions get the median std
  (`floored_stats`).
- MFID: `engine.metrics.mfid` on heading-normalised poses (``canonical_pose``), so the
  partner facing the lead does not count as a difference. Its lead half compares
  with the lead *as an aligned partner copies it* (`engine.baselines.lead_target`).
  The seeds' frames are pooled, each seed under its lambda phase (a method whose
  partner does not depend on lambda is masked under every seed's phase); the two
  halves are weighted by their frames, as the paper's sums over frame indices are.
- GenDiv: `gen_div` of the seeds' kinetic features per window, normalised like FID_k;
  0 for deterministic methods.
- BAS: `beat_align_score` against the music features' beat column.
- FID_cd, Div_cd: follower-leader unit features vs the real pairs'.
- BED: beat echo distance lead -> partner, seconds. Foot sliding: share of foot
  contacts that slide. Aligned error: mean joint error (mm) to the lead target on
  aligned frames.
- Seams and smoothness (`engine.metrics.seam_ratios`, on the unit grid from frame 0):
  seam ratio (acceleration on a unit's first frame / on its median phase; ~1.1 for
  real dancers), last-frame ratio (its last frame / median; ~0 = frozen last
  frame), acceleration p99 (m/s^2, all joints and frames), frame jump p99.9 (m, the
  per-step largest joint displacement). Means over takes.
- Couple: torso overlap share (frames with torso centroids < 0.15 m apart
  horizontally; mean over takes), minimum gap (m, minimum over takes), couple
  distance (median horizontal pelvis distance in the lead's statures: median head
  height minus lowest foot height), facing (median angle, degrees, between the
  partner's heading and the direction to the lead), bearing (median angle, degrees,
  between the lead's heading and its direction to the partner: 0 in front of the
  lead, 90 at its side), hands held (share of frames with a partner hand within 0.15 m
  of the lead's opposite hand). Means over takes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from dany.engine.evaluation import SAMPLES
from dany.engine.evaluation.baselines import (
    AblationEngine,
    NearestNeighbour,
    copy_lead,
    lead_target,
    mirror_lead,
    random_walk,
    used_codes,
)
from dany.engine.evaluation.metrics import (
    FeatureStats,
    acceleration_p99,
    aligned_position_error,
    bearing,
    beat_align_score,
    beat_echo_distance,
    beat_frames,
    couple_distance,
    div_cd,
    duet_unit_features,
    facing,
    fid_cd,
    foot_sliding_rate,
    frame_jump_p999,
    frechet_distance,
    gen_div,
    hands_held,
    mean_pairwise_distance,
    mfid,
    motion_features,
    pelvis_jolt_p95,
    seam_ratios,
    torso_overlap,
    touch_down_rate,
)
from dany.engine.evaluation.metrics.beats import BAILANDO_FPS, BAILANDO_SIGMA, BAILANDO_SMOOTH
from dany.engine.evaluation.metrics.couple import torso_distance
from dany.engine.evaluation.metrics.smoothness import phase_acceleration
from dany.engine.evaluation.musicality import NULL_SHIFTS, alignment_row
from dany.engine.model.danymodel import DanyModel
from dany.engine.model.lam import aligned_units, seed_phase
from dany.engine.motion.take import Take
from dany.engine.music.layout import BEAT
from dany.engine.runtime import offline
from dany.engine.runtime.controls import Controls
from dany.engine.runtime.stream import StreamEngine

BASELINES = ("copy_lead", "mirror_lead", "nn_retrieval", "random_walk")
ABLATIONS = ("no_dmtd", "no_dpgd")
METHODS = (*BASELINES, "dany", *ABLATIONS, "real_partner")
LABELS = {
    "copy_lead": "Copy lead",
    "mirror_lead": "Mirror lead",
    "nn_retrieval": "NN retrieval",
    "random_walk": "Random walk",
    "dany": "DanY",
    "no_dmtd": "DanY w/o DMTD",
    "no_dpgd": "DanY w/o DPGD",
    "real_partner": "Real partner (reference)",
}
METRICS = (
    "mfid",
    "mfid_lead",
    "mfid_partner",
    "fid_k",
    "fid_g",
    "div_k",
    "div_g",
    "gen_div",
    "bas",
    "fid_cd",
    "div_cd",
    "bed_s",
    "foot_sliding",
    "steps_per_s",
    "aligned_error_mm",
    "seam_ratio",
    "last_frame_ratio",
    "accel_p99",
    "pelvis_jolt",
    "jump_p999_m",
    "torso_overlap",
    "min_gap_m",
    "couple_distance",
    "facing_deg",
    "bearing_deg",
    "hands_held",
)
DETERMINISTIC = ("copy_lead", "mirror_lead", "nn_retrieval", "real_partner")
LAMBDA_FREE = (*BASELINES, "real_partner")  # their output does not depend on lambda, only the mask does


@dataclass(frozen=True)
class EvalConfig:
    """What to run: lambdas, seeds, methods and the sampler settings."""

    lambdas: tuple[float, ...] = (0.0, 0.2, 0.5, 0.6, 0.8, 1.0)
    samples: int = SAMPLES  # seeds per stochastic method (GenDiv needs 2 or more)
    methods: tuple[str, ...] = METHODS
    controls: Controls = field(default_factory=Controls)
    table_lambda: float = 0.5  # the paper's Table 3
    ablation_lambda: float = 0.6  # the paper's Table 5
    max_frames: int = 1200  # Bailando cuts every sequence to 1200 frames
    segment_frames: int = 120  # FID_k/g, Div, GenDiv on windows this long (0: whole takes, as Bailando)
    segment_hop: int = 30
    walk_stay: float = 0.5  # random walk: chance a unit keeps the previous code
    seed: int = 0
    forecast: bool = False  # DanY and its ablations make each unit a unit ahead, as `dany live --forecast`

    def __post_init__(self) -> None:
        unknown = sorted(set(self.methods) - set(METHODS))
        if unknown:
            raise ValueError(f"unknown methods {', '.join(unknown)} (choose from {', '.join(METHODS)})")
        if self.samples < 1:
            raise ValueError("samples must be at least 1")
        bad = [lam for lam in self.lambdas if not 0.0 <= lam <= 1.0]
        if bad or not self.lambdas:
            raise ValueError(f"lambdas must be one or more values in [0, 1], got {list(self.lambdas)}")

    def lambdas_for(self, method: str) -> list[float]:
        """The lambdas a method runs at: ablations at the ablation lambda only, DanY also at both tables'."""
        if method in ABLATIONS:
            wanted: set[float] = {self.ablation_lambda}
        elif method == "dany":
            wanted = {*self.lambdas, self.table_lambda, self.ablation_lambda}
        else:
            wanted = {*self.lambdas, self.table_lambda}
        return sorted(wanted)


Partners = list[tuple[np.ndarray, np.ndarray]]  # per take: (partner (T,24,3), aligned (T,))
Progress = Callable[[int, int, str], None]


def _schedule_mask(n_frames: int, lam: float, unit: int, seed: int) -> np.ndarray:
    """Per-frame aligned flags of the stream's lambda rule under the seed's phase (what an engine
    run would mark)."""
    return np.repeat(aligned_units(-(-n_frames // unit), lam, phase=seed_phase(seed)), unit)[:n_frames]


class Runner:
    """Produces partners for each (method, lambda, seed) on the held-out takes."""

    def __init__(
        self,
        model: DanyModel,
        takes: Sequence[Take],
        train: Sequence[Take],
        cfg: EvalConfig,
        device: str = "cpu",
    ) -> None:
        self.model, self.takes, self.cfg, self.device = model, list(takes), cfg, device
        self.unit = model.cfg.unit_frames
        self._nn = NearestNeighbour.fit(train, self.unit) if "nn_retrieval" in cfg.methods else None
        self._walk_codes = used_codes(model, train) if "random_walk" in cfg.methods else None
        self._cache: dict[tuple, list] = {}  # (method[, seed]) or (method, lambda, seed) -> partners
        self.partner_s = 0.0  # seconds of partner motion the model methods generated
        self.generation_s = 0.0  # and the wall time it took

    @property
    def all_seeds(self) -> list[int]:
        """The seeds a stochastic method runs (each under its own lambda phase)."""
        return [self.cfg.seed + i for i in range(self.cfg.samples)]

    def seeds(self, method: str) -> list[int]:
        return self.all_seeds[:1] if method in DETERMINISTIC else self.all_seeds

    def run(self, method: str, lam: float, seed: int) -> Partners:
        """Partners and aligned masks for every held-out take."""
        if method in LAMBDA_FREE:
            key = (method,) if method in DETERMINISTIC else (method, seed)  # the seed: only its mask
            if key not in self._cache:
                self._cache[key] = [self._free(method, take, seed) for take in self.takes]
            return [(p, _schedule_mask(len(p), lam, self.unit, seed)) for p in self._cache[key]]
        if (method, lam, seed) not in self._cache:
            self._batch(method, lam, seed)
        return self._cache[(method, lam, seed)]

    def _batch(self, method: str, lam: float, seed: int) -> None:
        """Every (lambda, seed) of a model method at once, per take: the stream engine's partners
        as one batch of solos (each placed alone), which dance exactly what each would alone."""
        pairs = [(x, s) for x in self.cfg.lambdas_for(method) for s in self.seeds(method)]
        pairs = [*pairs, (lam, seed)] if (lam, seed) not in pairs else pairs
        pairs = [p for p in pairs if (method, *p) not in self._cache]
        kw = {
            "partners": len(pairs),
            "lambdas": [x for x, _ in pairs],
            "seeds": [s for _, s in pairs],
            "phases": [seed_phase(s) for _, s in pairs],
            "together": False,
            "device": self.device,
            "forecast": self.cfg.forecast,
        }
        outs: list[Partners] = [[] for _ in pairs]
        for take in self.takes:
            if method == "dany":
                engine = StreamEngine(self.model, self.cfg.controls, **kw)
            else:
                engine = AblationEngine(
                    self.model, self.cfg.controls, without=method.removeprefix("no_"), **kw
                )
            started = time.perf_counter()
            _, _, results = offline.run_engine(engine, take.lead, take.music)
            self.generation_s += time.perf_counter() - started
            self.partner_s += len(pairs) * len(take.lead) / self.model.cfg.fps
            n, f = len(take.lead), self.unit
            for i in range(len(pairs)):
                units = [r.members[i] for r in results]
                partner = np.concatenate([u.partner for u in units])[:n]
                outs[i].append((partner, np.repeat([u.aligned for u in units], f)[:n]))
        for (x, s), out in zip(pairs, outs, strict=True):
            self._cache[(method, x, s)] = out

    def _free(self, method: str, take: Take, seed: int) -> np.ndarray:
        if method == "copy_lead":
            return copy_lead(self.model, take.lead)
        if method == "mirror_lead":
            return mirror_lead(self.model, take.lead)
        if method == "nn_retrieval":
            assert self._nn is not None
            return self._nn(self.model, take.lead)
        if method == "random_walk":
            assert self._walk_codes is not None
            return random_walk(self.model, take.lead, self._walk_codes, seed=seed, stay=self.cfg.walk_stay)
        assert take.partner is not None
        return take.partner


def segments(sequences: Sequence[np.ndarray], length: int, hop: int) -> list[np.ndarray]:
    """Windows of `length` frames every `hop` frames of each sequence; length 0: the sequences whole.

    A sequence shorter than `length` gives itself whole.
    """
    if length <= 0:
        return list(sequences)
    out = []
    for seq in sequences:
        starts = range(0, len(seq) - length + 1, max(1, hop)) if len(seq) >= length else [0]
        out += [seq[s : s + length] for s in starts]
    return out


def floored_stats(real: np.ndarray) -> FeatureStats:
    """Bailando's normalisation (the real set's mean and std); zero-spread dimensions get the median std.

    Some geometric features never fire in the real partners (8 of 32 on the CMU
    salsa partners); Bailando divides them by 1e-10, so one generated frame that
    fires one makes FID_g astronomical. Giving them the median spread of the other
    dimensions counts such a difference like one in a typical feature instead.
    """
    stats = FeatureStats.fit(real)
    spread = stats.std > 1e-8
    if spread.all() or not spread.any():
        return stats
    std = np.where(spread, stats.std, np.median(stats.std[spread]))
    return FeatureStats(stats.mean, std)


class Scorer:
    """Every metric of one set of partners (one per held-out take) against the real pairs."""

    def __init__(self, model: DanyModel, takes: Sequence[Take], segment: int = 0, hop: int = 1) -> None:
        self.fps = model.cfg.fps
        self.unit = model.cfg.unit_frames
        self.segment, self.hop = segment, hop
        self.takes = list(takes)
        self.leads = [t.lead for t in takes]
        self.partners = [t.partner for t in takes]
        self.targets = [lead_target(model, t.lead) for t in takes]
        self.beats = [
            beat_frames(t.music[:, BEAT]) if t.music is not None else np.zeros(0, int) for t in takes
        ]
        self.real_k, self.real_g = motion_features(segments(self.partners, segment, hop), self.fps)
        self.stats_k, self.stats_g = floored_stats(self.real_k), floored_stats(self.real_g)
        real_units = np.concatenate(
            [duet_unit_features(l, p, self.unit) for l, p in zip(self.leads, self.partners, strict=True)]
        )
        self.duet_stats = FeatureStats.fit(real_units)

    def sequence_metrics(self, gens: Sequence[np.ndarray]) -> dict[str, float]:
        """FID_k, FID_g, Div_k, Div_g of the generated segments against the real partners' segments."""
        gen_k, gen_g = motion_features(segments(gens, self.segment, self.hop), self.fps)
        out: dict[str, float] = {}
        for name, real, gen, stats in (
            ("k", self.real_k, gen_k, self.stats_k),
            ("g", self.real_g, gen_g, self.stats_g),
        ):
            if len(real) < 2 or len(gen) < 2:  # a Fréchet distance needs two samples a side
                out[f"fid_{name}"] = out[f"div_{name}"] = math.nan
                continue
            out[f"fid_{name}"] = frechet_distance(stats.apply(gen), stats.apply(real))
            out[f"div_{name}"] = mean_pairwise_distance(stats.apply(gen))
        return out

    def score(self, partners: Partners) -> dict[str, float]:
        """One value per metric (NaN where undefined, e.g. aligned error at lambda 0)."""
        gens = [p for p, _ in partners]
        masks = [m for _, m in partners]
        out: dict[str, float] = {}
        out.update(self.sequence_metrics(gens))
        out["bas"] = _nanmean(
            [beat_align_score(g, b, self.fps) for g, b in zip(gens, self.beats, strict=True)]
        )
        out["fid_cd"] = fid_cd(self.leads, gens, self.partners, unit=self.unit)
        out["div_cd"] = div_cd(self.leads, gens, stats=self.duet_stats, unit=self.unit)
        out["bed_s"] = _nanmean(
            [beat_echo_distance(l, g, self.fps) for l, g in zip(self.leads, gens, strict=True)]
        )
        out["foot_sliding"] = _nanmean([foot_sliding_rate(g, self.fps) for g in gens])
        out["aligned_error_mm"] = aligned_position_error(gens, self.targets, masks)
        out.update(self.partner_metrics(gens))
        return out

    def partner_metrics(self, gens: Sequence[np.ndarray]) -> dict[str, float]:
        """Seams, smoothness and couple placement: means over takes (the minimum gap: the minimum)."""
        seams = [seam_ratios(g, self.unit, self.fps) for g in gens]
        overlaps = [torso_overlap(l, g) for l, g in zip(self.leads, gens, strict=True)]
        gaps = [gap for _, gap in overlaps if not math.isnan(gap)]
        return {
            "seam_ratio": _nanmean([s for s, _ in seams]),
            "last_frame_ratio": _nanmean([last for _, last in seams]),
            "accel_p99": _nanmean([acceleration_p99(g, self.fps) for g in gens]),
            "pelvis_jolt": _nanmean([pelvis_jolt_p95(g, self.fps) for g in gens]),
            "steps_per_s": _nanmean([touch_down_rate(g, self.fps) for g in gens]),
            "jump_p999_m": _nanmean([frame_jump_p999(g) for g in gens]),
            "torso_overlap": _nanmean([share for share, _ in overlaps]),
            "min_gap_m": min(gaps) if gaps else math.nan,
            "couple_distance": _nanmean(
                [couple_distance(l, g) for l, g in zip(self.leads, gens, strict=True)]
            ),
            "facing_deg": _nanmean([facing(l, g) for l, g in zip(self.leads, gens, strict=True)]),
            "bearing_deg": _nanmean([bearing(l, g) for l, g in zip(self.leads, gens, strict=True)]),
            "hands_held": _nanmean([hands_held(l, g) for l, g in zip(self.leads, gens, strict=True)]),
        }

    def profiles(self, samples: Sequence[Partners]) -> dict[str, list[float]]:
        """What the partner-quality plots draw, over takes and seeds: the acceleration per phase of
        the unit over its median phase, and the histogram of torso distances to the lead."""
        phases, dists = [], []
        for partners in samples:
            for (g, _), lead in zip(partners, self.leads, strict=True):
                a = phase_acceleration(g, self.unit, self.fps)
                med = float(np.nanmedian(a)) if np.isfinite(a).any() else float("nan")
                if med > 0:
                    phases.append(a / med)
                dists.append(torso_distance(lead, g))
        counts, _ = np.histogram(np.concatenate(dists), bins=PROFILE_BINS)
        return {
            "phase_acceleration": np.nanmean(phases, axis=0).tolist() if phases else [],
            "torso_distance_bins": PROFILE_BINS.tolist(),
            "torso_distance_share": (counts / max(1, counts.sum())).tolist(),
        }

    def mfid(self, samples: Sequence[Partners]) -> dict[str, float]:
        """MFID and its halves over every sample's frames pooled (each sample under its own mask)."""
        gens = [g for partners in samples for g, _ in partners]
        masks = [m for partners in samples for _, m in partners]
        n = len(samples)
        m = mfid(
            gens,
            self.targets * n,
            self.partners * n,
            masks,
            feature="canonical_pose",
            fps=self.fps,
            unit=self.unit,
        )
        return {"mfid": m.mfid, "mfid_lead": m.fid_lead, "mfid_partner": m.fid_partner}

    def gen_div(self, samples: Sequence[Partners]) -> float:
        """GenDiv over seeds: per window, the seeds' kinetic features (scaled as FID_k); 0 for one seed."""
        if len(samples) < 2:
            return 0.0
        per_seed = [segments([p for p, _ in s], self.segment, self.hop) for s in samples]
        groups = [list(g) for g in zip(*per_seed, strict=True)]
        return gen_div(groups, self.fps, feature="kinetic", stats=self.stats_k)


PROFILE_BINS = np.linspace(0.0, 2.0, 41)  # m: torso distance histogram bins


def _nanmean(values: Sequence[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _summary(per_seed: list[dict[str, float]]) -> tuple[dict[str, float], dict[str, float]]:
    """Mean and standard deviation over seeds of each metric (NaN-aware)."""
    mean, std = {}, {}
    for k in per_seed[0]:
        vals = np.array([d[k] for d in per_seed], dtype=np.float64)
        ok = vals[~np.isnan(vals)]
        mean[k] = float(ok.mean()) if len(ok) else float("nan")
        std[k] = float(ok.std()) if len(ok) else float("nan")
    return mean, std


def cut(takes: Sequence[Take], max_frames: int) -> list[Take]:
    """Takes trimmed to their first max_frames frames (Bailando's 1200)."""
    out = []
    for t in takes:
        sl = slice(0, max_frames)
        out.append(
            Take(
                t.name,
                t.lead[sl],
                t.fps,
                None if t.partner is None else t.partner[sl],
                None if t.music is None else t.music[sl],
            )
        )
    return out


def evaluate(
    model: DanyModel,
    takes: Sequence[Take],
    train: Sequence[Take],
    cfg: EvalConfig | None = None,
    *,
    device: str = "cpu",
    progress: Progress | None = None,
) -> dict:
    """Score every configured method at its lambdas on the held-out `takes`.

    `takes` need partners (the real partner is the reference) and music features
    (for the guidance and the beat score); `train` are the training pairs the
    nearest-neighbour baseline retrieves from. Returns a JSON-ready dict:
    ``settings`` (frame rate, BAS sigma, takes, ...) and ``runs``, a list of
    {method, label, lambda, samples, metrics, std}.
    """
    cfg = cfg or EvalConfig()
    if not takes:
        raise ValueError("no held-out takes to evaluate on")
    missing = [t.name for t in takes if t.partner is None]
    if missing:
        raise ValueError(f"held-out takes need a real partner to compare with: {', '.join(missing)}")
    takes = cut(takes, cfg.max_frames)
    runner = Runner(model, takes, train, cfg, device)
    scorer = Scorer(model, takes, cfg.segment_frames, cfg.segment_hop)
    jobs = [(m, lam, s) for m in cfg.methods for lam in cfg.lambdas_for(m) for s in runner.seeds(m)]
    outputs: dict[tuple[str, float], list[Partners]] = {}
    for i, (method, lam, seed) in enumerate(jobs):
        if progress is not None:
            progress(i, len(jobs), f"{method} lambda={lam:g} seed={seed}")
        outputs.setdefault((method, lam), []).append(runner.run(method, lam, seed))
    if progress is not None:
        progress(len(jobs), len(jobs), "scoring")
    runs = []
    for (method, lam), samples in outputs.items():
        mean, std = _summary([scorer.score(s) for s in samples])
        mean["gen_div"], std["gen_div"] = scorer.gen_div(samples), 0.0
        masked = samples
        if method in DETERMINISTIC:  # its one partner under every seed's phase (it ignores the mask)
            masked = [runner.run(method, lam, s) for s in runner.all_seeds]
        for key, value in scorer.mfid(masked).items():
            mean[key], std[key] = value, 0.0
        runs.append(
            {
                "method": method,
                "label": LABELS[method],
                "lambda": lam,
                "samples": len(samples),
                "metrics": {k: mean[k] for k in METRICS},
                "std": {k: std[k] for k in METRICS},
            }
        )
    profiles = {
        method: scorer.profiles(samples)
        for (method, lam), samples in outputs.items()
        if abs(lam - cfg.table_lambda) < 1e-9
    }
    generation = {
        "partner_s": runner.partner_s,
        "wall_s": runner.generation_s,
        "realtime_factor": runner.partner_s / runner.generation_s if runner.generation_s else math.nan,
    }
    return {
        "settings": _settings(model, takes, cfg),
        "runs": runs,
        "profiles": profiles,
        "generation": generation,  # the model methods' partners: seconds of motion per second
    }


def _settings(model: DanyModel, takes: Sequence[Take], cfg: EvalConfig) -> dict:
    fps = model.cfg.fps
    return {
        "fps": fps,
        "unit_frames": model.cfg.unit_frames,
        "bas_sigma_frames": BAILANDO_SIGMA * fps / BAILANDO_FPS,
        "bas_sigma_s": BAILANDO_SIGMA / BAILANDO_FPS,
        "beat_smoothing_frames": BAILANDO_SMOOTH * fps / BAILANDO_FPS,
        "held_out": [t.name for t in takes],
        "frames": {t.name: len(t) for t in takes},
        "max_frames": cfg.max_frames,
        "segment_frames": cfg.segment_frames,
        "segment_hop": cfg.segment_hop,
        "samples": cfg.samples,
        "lambdas": list(cfg.lambdas),
        "table_lambda": cfg.table_lambda,
        "ablation_lambda": cfg.ablation_lambda,
        "controls": asdict(cfg.controls),
        "walk_stay": cfg.walk_stay,
        "forecast": cfg.forecast,
        "mfid_feature": "canonical_pose",
        "metrics": list(METRICS),
    }


MUSIC_METHODS = ("dany", "nn_retrieval", "real_partner")  # the baselines cannot hear; they show chance


def music_study(
    model: DanyModel,
    takes: Sequence[Take],
    beats: Sequence[np.ndarray],
    train: Sequence[Take],
    cfg: EvalConfig | None = None,
    *,
    device: str = "cpu",
    lambdas: Sequence[float] | None = None,
) -> dict:
    """Beat alignment of each method's partner to the music's beats (`musicality`), per lambda.

    `takes` carry the music's features; `beats` are its beat frames per take. DanY
    runs with the music and, for the same seeds, without it. Returns
    {"lambdas", "rows": [{method, lambda, bas, bas_null, lift_over_null, ...}]}.
    """
    cfg = cfg or EvalConfig()
    lambdas = sorted({0.0, cfg.table_lambda} if lambdas is None else set(lambdas))
    takes = cut(takes, cfg.max_frames)
    quiet = [Take(t.name, t.lead, t.fps, t.partner) for t in takes]
    methods = [m for m in MUSIC_METHODS if m in cfg.methods or m == "dany"]
    runner = Runner(model, takes, train, replace(cfg, methods=tuple(methods)), device)
    silent = Runner(model, quiet, train, replace(cfg, methods=("dany",)), device)
    beats = [np.asarray(b)[np.asarray(b) < len(t)] for b, t in zip(beats, takes, strict=True)]
    rows = []
    for method in methods:
        for lam in lambdas if method == "dany" else [cfg.table_lambda]:
            per_seed = []
            for seed in runner.seeds(method):
                heard = [p for p, _ in runner.run(method, lam, seed)]
                unheard = [p for p, _ in silent.run(method, lam, seed)] if method == "dany" else None
                per_seed.append(alignment_row(heard, unheard, beats, model.cfg.fps))
            mean, _ = _summary(per_seed)
            rows.append({"method": method, "label": LABELS[method], "lambda": lam, **mean})
    return {"lambdas": list(lambdas), "null_shifts": list(NULL_SHIFTS), "rows": rows}


def find_run(results: dict, method: str, lam: float) -> dict | None:
    """The run of `method` at `lam` in an `evaluate` result, or None."""
    for run in results["runs"]:
        if run["method"] == method and abs(run["lambda"] - lam) < 1e-9:
            return run
    return None
