"""Scores candidate metrics on a labelled validation pool and applies the selection rule of docs/selection.md.

    SSDM_DATA_ROOT=../shared/data python benchmarks/pool_select.py --pool indoor \\
        --candidate today=pretrained:mccnn_fst_mb --candidate fe0a880=old_mb.pt@mccnn_fst:middlebury \\
        --against today

A candidate is ``LABEL=WEIGHTS``: ``ad`` or ``census`` (9x9), ``pretrained:NAME`` (the shipped weights, with their own pipeline settings,
``zoo.pipeline_settings``), an ``ssdm fit`` checkpoint, or a state dict ``FILE.pt@MODEL:PRESET`` (``zoo.get_model``'s
name and preset: weights from an older commit). Per pool pair: bad-3 % of the WTA map and of the map after the
pipeline (the pool's preset: ``middlebury`` indoors, ``kitti2012`` / ``kitti2015`` on KITTI) on the non-occluded GT
pixels (``noc``) and on every GT pixel (``all``), beside AD 9x9's WTA and OpenCV SGBM (3WAY, blockSize 5, P1 8·25,
P2 32·25, its invalid pixels filled from the background: the smaller of the nearest valid disparities on the row) on
the same pixels; the mean and the worst pair. ``--against LABEL`` applies the rule: a candidate replaces LABEL only if
it is better on the mean in WTA and after the pipeline (every GT pixel) and not worse by more than 0.5 points on any
pair; within one point on a mean, 3 seeds decide: ``--seeds NAME=s0,s1,s2`` adds their mean, pair by pair, which the
rule judges. ``--tune LABEL`` searches that candidate's pipeline
settings on the pool (a coordinate search, two rounds, from its own settings or the preset's; ``--search scale``: the
settings that follow the similarity's scale, ``refine``: the steps after them), scores the best and applies the rule
to it against the settings it started from: a kept result is what ``zoo.PIPELINE_SETTINGS`` stores. ``--settings
LABEL=JSON`` scores a candidate with given settings instead of its own. ``--card POOL_JSON LABEL`` prints a model
card's pool table from an earlier run. Writes ``pool.json`` and ``pool.md`` into a new dated folder of ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from datetime import datetime
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parent.parent
TOLERANCE = 0.5  # points: no pair worse by more than this (docs/selection.md, rule 1)
SEEDS_WITHIN = 1.0  # points: means closer than this need 3 seeds (rule 2)

# The coordinate search of --tune (docs/selection.md, rule 3), written before its runs: each setting in turn takes
# each of its values with the others at the best found so far; two rounds. The SGM penalties move together (their
# ratio is MC-CNN's), as a factor of the preset's. Adaptive support weights were in the first list and are left out:
# on the indoor pool they cost about 30 times the rest of the pipeline (6 minutes for 11 pairs on 2 cores), for 0.34
# points on that day's mccnn_fst_mb; they stay a setting a user turns on (`asw: true`; the preset `middlebury_asw` is
# deprecated). (Measured again on 2026-12-25: the ASW step alone 22 s for the pool's 11 volumes, on
# Motorcycle-quarter 4.5 s against 0.5 s for the rest.)
SEARCH: dict[str, tuple] = {
    "penalty_scale": (0.25, 0.5, 1.0, 2.0),
    "sgm": (True, False),
    "tau_so": (0.02, 0.08, 0.3),
    "alpha1": (1.0, 1.5, 2.5),
    "lr_check": (False, True),
}


# A second search (--search refine), written on 2026-12-24 after the first had run and before its own runs: from a
# weight's own settings, the refinement steps after SGM and the left-right check's threshold.
REFINE: dict[str, tuple] = {
    "lr_threshold": (1.1, 2.1),
    "fill_mismatches": (True, False),
    "median_size": (3, 5, 7),
    "blur_t": (1.0, 2.0, 5.0),
    "penalty_scale": (0.7, 1.0, 1.4),
}
SEARCHES = {"scale": SEARCH, "refine": REFINE}


def pool_preset(pool: str, name: str) -> str:
    if pool == "indoor":
        return "middlebury"
    return "kitti2015" if "kitti2015" in name else "kitti2012"


def load_candidate(spec: str):
    """``(metric, shipped name or None)`` of a candidate's weights."""
    import zoo

    if spec.startswith("pretrained:"):
        name = spec.split(":", 1)[1]
        return zoo.pretrained(name).eval(), name
    if spec in zoo.list_models() and not zoo.get_model(spec).trainable:  # ad, census: no weights
        return zoo.get_model(spec, preset="kitti").eval(), None
    if "@" in spec:
        path, _, arch = spec.rpartition("@")
        model, _, preset = arch.partition(":")
        metric = zoo.get_model(model, **({"preset": preset} if preset else {}))
        metric.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
        return metric.eval(), None
    from ssdm_lightning.training.module import metric_from_checkpoint

    return metric_from_checkpoint(spec).eval(), None


def sgbm_filled(left: np.ndarray, right: np.ndarray, max_disparity: int) -> np.ndarray:
    """OpenCV SGBM 3WAY ``(H, W)`` with every invalid pixel filled from the background: the smaller of the nearest
    valid disparities to its left and right on its row (0 on a row without any)."""
    import cv2

    ndisp = int(np.ceil((max_disparity + 1) / 16) * 16)
    matcher = cv2.StereoSGBM_create(minDisparity=0, numDisparities=ndisp, blockSize=5, P1=8 * 25, P2=32 * 25,
                                    uniquenessRatio=10, speckleWindowSize=100, speckleRange=2, disp12MaxDiff=1,
                                    mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)  # fmt: skip
    out = matcher.compute(left.astype(np.uint8), right.astype(np.uint8)).astype(np.float32) / 16.0
    valid = out >= 0
    width = out.shape[1]
    columns = np.broadcast_to(np.arange(width), out.shape)
    rows = np.arange(out.shape[0])[:, None]
    before = np.maximum.accumulate(np.where(valid, columns, -1), axis=1)  # nearest valid column to the left
    after = np.minimum.accumulate(np.where(valid, columns, width)[:, ::-1], axis=1)[:, ::-1]  # to the right
    from_left = np.where(before >= 0, out[rows, np.clip(before, 0, width - 1)], np.inf)
    from_right = np.where(after < width, out[rows, np.clip(after, 0, width - 1)], np.inf)
    fill = np.minimum(from_left, from_right)
    return np.where(valid, out, np.where(np.isfinite(fill), fill, 0.0)).astype(np.float32)


def bad3(disparity: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> float:
    return 100.0 * float(((np.abs(disparity - gt) > 3.0) & mask).sum() / max(int(mask.sum()), 1))


class Pool:
    """The pool's pairs, loaded once, with their GT masks, normalised images and baselines."""

    def __init__(self, pool: str, root: str, max_disparity: int | None = None) -> None:
        import zoo
        from datamodules import PoolDataModule
        from datamodules.pairs import normalize_image

        self.name = pool
        module = PoolDataModule(pool=pool, root=root, max_disparity=max_disparity)
        self.pairs = []
        self.lazy_pairs = module.pairs("test")
        ad = zoo.get_model("ad", preset="kitti")
        for lazy in self.lazy_pairs:
            pair = lazy.load()
            left = torch.from_numpy(normalize_image(pair.left))[None, None]
            right = torch.from_numpy(normalize_image(pair.right))[None, None]
            masks = {"noc": pair.nonocc & pair.valid, "all": pair.valid}
            entry = {
                "name": pair.name,
                "gt": pair.disparity,
                "masks": masks,
                "left": left,
                "right": right,
                "d": pair.max_disparity,
                "preset": pool_preset(pool, pair.name),
            }
            with torch.inference_mode():
                from ssdm_lightning.evaluation.metrics import wta_disparity

                ad_map = wta_disparity(ad.cost_volume(left, right, pair.max_disparity))[0].numpy()
            sgbm = sgbm_filled(pair.left, pair.right, pair.max_disparity)
            entry["baselines"] = {
                f"{what}_{m}": bad3(image, pair.disparity, mask)
                for what, image in (("ad_9x9", ad_map), ("sgbm", sgbm))
                for m, mask in masks.items()
            }
            self.pairs.append(entry)
            print(
                f"  {pair.name}: AD 9x9 {entry['baselines']['ad_9x9_all']:.2f}, SGBM {entry['baselines']['sgbm_all']:.2f}"
                " (every GT pixel)",
                flush=True,
            )
        self.left_out = module.left_out


def pipeline_config(preset: str, settings: dict):
    """The preset's :class:`~ssdm_lightning.pipeline.PipelineConfig` with ``settings`` (``penalty_scale`` multiplies
    pi1 and pi2)."""
    from ssdm_lightning.pipeline import PipelineConfig

    settings = dict(settings)
    scale = settings.pop("penalty_scale", 1.0)
    config = PipelineConfig.preset(preset, similarity="cosine01", **settings)
    config.pi1, config.pi2 = config.pi1 * scale, config.pi2 * scale
    return config


def stored_settings(settings: dict, presets: list[str]) -> dict[str, dict]:
    """What ``zoo.PIPELINE_SETTINGS`` stores for tuned ``settings``: per preset, plain PipelineConfig fields
    (``penalty_scale`` becomes that preset's pi1 and pi2)."""
    from ssdm_lightning.pipeline import PipelineConfig

    out = {}
    for preset in presets:
        fields = dict(settings)
        scale = fields.pop("penalty_scale", 1.0)
        if scale != 1.0:  # of the settings' own penalties where they have them, else of the preset's
            base = PipelineConfig.preset(preset, **fields)
            fields.update(pi1=round(base.pi1 * scale, 4), pi2=round(base.pi2 * scale, 4))
        out[preset] = fields
    return out


def volumes(metric, pool: Pool, precision: str = "32") -> list[torch.Tensor]:
    """Each pool pair's similarity volume, the towers in ``precision`` as ``disparity()`` runs them (``"bf16"``:
    under bf16 autocast, the similarities accumulated in float32; ``"auto"``: bf16 where the CPU computes it
    natively, said in one line where it does not)."""
    import contextlib

    from ssdm_lightning.system.hardware import tower_precision

    dtype, line = tower_precision(precision, "cpu")
    if line:
        print(line, flush=True)
    towers = contextlib.nullcontext() if dtype is None else torch.autocast("cpu", dtype=dtype)
    with torch.inference_mode(), towers:
        return [metric.cost_volume(p["left"], p["right"], p["d"]).float() for p in pool.pairs]


def score(pool: Pool, volume_list: list[torch.Tensor], settings: dict | None, wta: bool = True) -> dict:
    """Per pair: ``wta_noc``, ``wta_all``, ``pipeline_noc``, ``pipeline_all`` (bad-3 %)."""
    from ssdm_lightning.evaluation.metrics import wta_disparity
    from ssdm_lightning.pipeline import PipelineWorkspace, run_pipeline

    workspace = PipelineWorkspace()
    rows = {}
    for pair, volume in zip(pool.pairs, volume_list):
        row = {}
        with torch.inference_mode():
            if wta:
                wta_map = wta_disparity(volume)[0].numpy()
                row.update({f"wta_{m}": bad3(wta_map, pair["gt"], mask) for m, mask in pair["masks"].items()})
            config = pipeline_config(pair["preset"], settings or {})
            out = run_pipeline(volume, None, pair["left"], pair["right"], config, workspace)[0].numpy()
        row.update({f"pipeline_{m}": bad3(out, pair["gt"], mask) for m, mask in pair["masks"].items()})
        rows[pair["name"]] = row
    workspace.clear()
    return rows


def mean(rows: dict, column: str) -> float:
    return float(np.mean([r[column] for r in rows.values()]))


def ratio(a: float, b: float) -> float:
    return a / b if b > 0 else float("nan")  # a perfect baseline (a fake pair) has no ratio


def seed_mean(results: dict, labels: list[str]) -> dict:
    """Per pair and column, the mean of the seeds' rows ``results[label]`` (rule 2 judges it)."""
    first = results[labels[0]]
    return {
        name: {column: float(np.mean([results[label][name][column] for label in labels])) for column in row}
        for name, row in first.items()
    }


def verdict(
    candidate: dict,
    shipped: dict,
    columns=("wta_all", "pipeline_all"),
    settings: bool = False,
    seeds: int = 1,
) -> tuple[bool, str]:
    """The rule of docs/selection.md: better on every column's mean, no pair worse by more than TOLERANCE.
    ``settings``: the candidate is pipeline settings of the same weights, which have no seeds to run, so a
    gain within SEEDS_WITHIN keeps the settings they are compared with. ``seeds``: the candidate is the mean
    of that many seeds (``seed_mean``); from 3, a gain within SEEDS_WITHIN is decided by them (rule 2)."""
    reasons, close = [], []
    for column in columns:
        a, b = mean(candidate, column), mean(shipped, column)
        if not a < b:
            reasons.append(f"{column} mean {a:.2f} is not below {b:.2f}")
        if abs(a - b) < SEEDS_WITHIN:
            close.append(column)
        worse = [
            (name, candidate[name][column] - shipped[name][column])
            for name in shipped
            if candidate[name][column] - shipped[name][column] > TOLERANCE
        ]
        if worse:
            name, by = max(worse, key=lambda w: w[1])
            reasons.append(f"{column}: {len(worse)} pair(s) worse by more than {TOLERANCE} (most: {name}, +{by:.2f})")
    if reasons:
        return False, "; ".join(reasons)
    if close and settings:
        return False, (
            f"gain within {SEEDS_WITHIN} point on {', '.join(close)}: settings of fixed weights have no "
            "seeds, so the settings compared with stay (docs/selection.md)"
        )
    if close and seeds >= 3:
        return True, f"passes on the mean of {seeds} seeds (within {SEEDS_WITHIN} point on {', '.join(close)}: rule 2)"
    if close:
        return True, f"passes, but within {SEEDS_WITHIN} point on {', '.join(close)}: 3 seeds decide (rule 2)"
    return True, "passes"


def tune(
    pool: Pool, volume_list: list[torch.Tensor], start: dict, log, search: dict[str, tuple] = SEARCH
) -> tuple[dict, dict, list]:
    """The coordinate search of ``search`` from ``start`` (objective: mean pipeline bad-3 on every GT pixel); the
    best settings, their rows and every tried ``(settings, mean)``."""
    from ssdm_lightning.pipeline import PipelineConfig

    presets = [PipelineConfig.preset(p) for p in sorted({pair["preset"] for pair in pool.pairs})]

    def canonical(settings: dict) -> dict:
        """Without the settings every preset of the pool already has (the same run under another name)."""
        return {
            k: v
            for k, v in settings.items()
            if not (v == 1.0 if k == "penalty_scale" else all(getattr(c, k) == v for c in presets))
        }

    best = canonical(start)
    cache: dict[str, tuple[dict, float]] = {}

    def objective(settings: dict) -> tuple[dict, float]:
        settings = canonical(settings)
        key = json.dumps(settings, sort_keys=True)
        if key not in cache:
            rows = score(pool, volume_list, settings, wta=False)
            cache[key] = (rows, mean(rows, "pipeline_all"))
            log(f"    {key}: {cache[key][1]:.2f}")
        return cache[key]

    best_rows, best_value = objective(best)
    for _ in range(2):
        for name, values in search.items():
            for value in values:
                trial = canonical({**best, name: value})
                rows, value_mean = objective(trial)
                if value_mean < best_value - 1e-9:
                    best, best_rows, best_value = trial, rows, value_mean
    tried = [(json.loads(k), v) for k, (_, v) in cache.items()]
    return best, best_rows, tried


def table_head(heads: list[str]) -> list[str]:
    """The header row of a Markdown table and the line below it."""
    return ["| " + " | ".join(heads) + " |", "|---" * len(heads) + "|"]


def table(title: str, pool: Pool, results: dict) -> str:
    """One Markdown table: per pair and per candidate WTA / pipeline on every GT pixel (non-occluded in
    brackets), AD 9x9 and SGBM; mean and worst rows; ratios to AD and SGBM on the mean."""
    labels = list(results)
    heads = (
        ["pair", "AD 9x9", "SGBM"] + [f"{label} WTA" for label in labels] + [f"{label} pipeline" for label in labels]
    )
    lines = [f"**{title}**", "", "bad-3 % on every GT pixel (non-occluded in brackets).", "", *table_head(heads)]

    def cell(all_value: float, noc_value: float) -> str:
        return f"{all_value:.2f} ({noc_value:.2f})"

    for pair in pool.pairs:
        name, base = pair["name"], pair["baselines"]
        cells = [cell(base["ad_9x9_all"], base["ad_9x9_noc"]), cell(base["sgbm_all"], base["sgbm_noc"])]
        cells += [cell(results[label][name]["wta_all"], results[label][name]["wta_noc"]) for label in labels]
        cells += [cell(results[label][name]["pipeline_all"], results[label][name]["pipeline_noc"]) for label in labels]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    base_rows = {p["name"]: p["baselines"] for p in pool.pairs}
    for label_row, reduce in (("mean", np.mean), ("worst", np.max)):
        cells = [
            cell(
                float(reduce([b[f"{k}_all"] for b in base_rows.values()])),
                float(reduce([b[f"{k}_noc"] for b in base_rows.values()])),
            )
            for k in ("ad_9x9", "sgbm")
        ]
        for source in ("wta", "pipeline"):
            cells += [
                cell(
                    float(reduce([r[f"{source}_all"] for r in results[label].values()])),
                    float(reduce([r[f"{source}_noc"] for r in results[label].values()])),
                )
                for label in labels
            ]
        lines.append(f"| **{label_row}** | " + " | ".join(cells) + " |")
    ad, sgbm = (float(np.mean([b[k] for b in base_rows.values()])) for k in ("ad_9x9_all", "sgbm_all"))
    lines += [
        "",
        "| candidate | WTA / AD 9x9 (mean) | pipeline / SGBM (mean) | pipeline below SGBM |",
        "|---|---|---|---|",
    ]
    for label in labels:
        below = sum(results[label][n]["pipeline_all"] < base_rows[n]["sgbm_all"] for n in base_rows)
        lines.append(
            f"| {label} | {ratio(mean(results[label], 'wta_all'), ad):.2f} | "
            f"{ratio(mean(results[label], 'pipeline_all'), sgbm):.2f} | {below}/{len(base_rows)} |"
        )
    return "\n".join(lines) + "\n"


def card_section(record: dict, label: str) -> str:
    """A model card's pool table for candidate ``label`` of a ``pool.json`` record: per pair its WTA, its pipeline
    with the preset's settings and with its own (where tuned), AD 9x9 and SGBM; mean and worst."""
    rows = record["results"]
    preset_rows = rows.get(f"{label} (preset)", rows[label])
    own_rows = rows.get(f"{label} (tuned)")
    heads = (
        ["pair", "WTA", "pipeline, preset's settings"]
        + (["pipeline, its own settings"] if own_rows else [])
        + ["AD 9x9", "OpenCV SGBM"]
    )
    lines = [
        f"Validation pool `{record['pool']}` ({record['machine']}; `benchmarks/pool_select.py`): bad-3 % on every "
        "GT pixel, non-occluded in brackets.",
        "",
        *table_head(heads),
    ]

    def cell(row: dict, stem: str) -> str:
        return f"{row[f'{stem}_all']:.2f} ({row[f'{stem}_noc']:.2f})"

    names = list(record["baselines"])
    table_rows = []
    for name in names:
        base = record["baselines"][name]
        values = [rows[label][name], preset_rows[name]] + ([own_rows[name]] if own_rows else [])
        table_rows.append((name, values, base))
        cells = (
            [cell(values[0], "wta"), cell(values[1], "pipeline")]
            + ([cell(values[2], "pipeline")] if own_rows else [])
            + [cell(base, "ad_9x9"), cell(base, "sgbm")]
        )
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    for title, reduce in (("mean", np.mean), ("worst", np.max)):

        def summary(key: str, index: int | None = None) -> str:
            source = [b for _, _, b in table_rows] if index is None else [v[index] for _, v, _ in table_rows]
            return (
                f"{float(reduce([r[f'{key}_all'] for r in source])):.2f} "
                f"({float(reduce([r[f'{key}_noc'] for r in source])):.2f})"
            )

        cells = (
            [summary("wta", 0), summary("pipeline", 1)]
            + ([summary("pipeline", 2)] if own_rows else [])
            + [summary("ad_9x9"), summary("sgbm")]
        )
        lines.append(f"| **{title}** | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def machine() -> str:
    from ssdm_lightning.system.hardware import cpu_model

    cpu = cpu_model()
    try:
        commit = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
        ).stdout.strip()
    except OSError:
        commit = "?"
    return f"{datetime.now():%Y-%m-%d}, {cpu}, {os.cpu_count()} cores, torch {torch.__version__}, commit {commit}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pool", choices=("indoor", "driving"))
    parser.add_argument("--candidate", action="append", default=[], metavar="LABEL=WEIGHTS")
    parser.add_argument(
        "--settings",
        action="append",
        default=[],
        metavar="LABEL=JSON",
        help="pipeline settings for a candidate instead of its own (e.g. '{\"penalty_scale\": 0.5}')",
    )
    parser.add_argument(
        "--precision",
        action="append",
        default=[],
        metavar="LABEL=PRECISION",
        help="the towers' precision for a candidate (32, bf16 or auto, as disparity()'s; default 32): the same "
        "weights twice, one in bf16, measure what bf16 inference changes",
    )
    parser.add_argument("--against", default=None, metavar="LABEL", help="apply the rule against this candidate")
    parser.add_argument(
        "--seeds",
        action="append",
        default=[],
        metavar="NAME=LABEL,LABEL,LABEL",
        help="a recipe's seeds (candidates): NAME is their mean pair by pair, which --against judges (rule 2)",
    )
    parser.add_argument("--tune", action="append", default=[], metavar="LABEL", help="search LABEL's pipeline settings")
    parser.add_argument(
        "--search",
        choices=sorted(SEARCHES),
        default="scale",
        help="the settings --tune searches: scale (SGM penalties, SGM, tau_so, alpha1, the left-right "
        "check) or refine (the steps after them)",
    )
    parser.add_argument("--data-root", default=os.environ.get("SSDM_DATA_ROOT"))
    parser.add_argument("--out", type=Path, default=Path("runs/pool"))
    parser.add_argument("--max-disparity", type=int, default=None, help="one range for every pair (default: each own)")
    parser.add_argument(
        "--card",
        nargs=2,
        metavar=("POOL_JSON", "LABEL"),
        default=None,
        help="print a model card's pool table for LABEL from an earlier run's pool.json, and stop",
    )
    args = parser.parse_args()
    if args.card is not None:  # the other options are not needed for it
        print(card_section(json.loads(Path(args.card[0]).read_text()), args.card[1]), end="")
        return
    if args.pool is None or not args.candidate:
        parser.error("--pool and at least one --candidate are needed (or --card)")
    if not args.data_root or not Path(args.data_root).is_dir():
        sys.exit("pool_select.py: set SSDM_DATA_ROOT (or --data-root) to the folder of real data")
    candidates = {}
    for item in args.candidate:
        label, sep, spec = item.partition("=")
        if not sep or not label or not spec:
            parser.error(f"--candidate takes LABEL=WEIGHTS, got {item!r}")
        candidates[label] = spec
    given = {}
    for item in args.settings:
        label, _, text = item.partition("=")
        if label not in candidates:
            parser.error(f"--settings names {label!r}, not a candidate ({', '.join(candidates)})")
        given[label] = json.loads(text)
    precisions = {}
    for item in args.precision:
        label, _, value = item.partition("=")
        if label not in candidates:
            parser.error(f"--precision names {label!r}, not a candidate ({', '.join(candidates)})")
        if value not in ("32", "bf16", "auto"):
            parser.error(f"--precision takes LABEL=32, LABEL=bf16 or LABEL=auto, got {item!r}")
        precisions[label] = value
    for label in [args.against, *args.tune]:
        if label is not None and label not in candidates:
            parser.error(f"{label!r} is not a candidate ({', '.join(candidates)})")
    recipes: dict[str, list[str]] = {}
    for item in args.seeds:
        name, _, labels = item.partition("=")
        members = [label for label in labels.split(",") if label]
        unknown = [label for label in members if label not in candidates]
        if not name or len(members) < 2 or unknown:
            parser.error(f"--seeds takes NAME=LABEL,LABEL,... of two or more candidates, got {item!r}")
        recipes[f"{name} (mean of {len(members)} seeds)"] = members
    import zoo

    facts = machine()  # date, CPU, torch, commit: once for the header, the table and the record
    print(f"pool {args.pool}: {facts}", flush=True)
    pool = Pool(args.pool, args.data_root, args.max_disparity)
    results, settings_used, tuned, shared = {}, {}, {}, {}
    for label, spec in candidates.items():
        metric, shipped = load_candidate(spec)
        presets = sorted({p["preset"] for p in pool.pairs})
        own = given.get(label)
        if own is None and shipped is not None and len(presets) == 1:
            own = zoo.pipeline_settings(shipped, presets[0])
        settings_used[label] = own or {}
        if shipped is not None:  # training never reads a pool image: the card's own training images, checked
            sys.path.insert(0, str(REPO / "benchmarks"))  # the other benchmarks
            import disjoint

            images = disjoint.card_training_images(spec)
            if images:
                seen, unchecked = disjoint.weights_shared(images, pool.lazy_pairs, args.data_root)
                shared[label] = seen
                print(
                    f"{label}: of its {len(images)} training images (model card), showing a pool image: "
                    + ("; ".join(f"{a} (= {b})" for a, b in seen) if seen else "none")
                    + (f" ({len(unchecked)} not under the data root)" if unchecked else ""),
                    flush=True,
                )
        towers = f", towers {precisions[label]}" if label in precisions else ""
        print(f"{label} ({spec}{towers}), pipeline settings {settings_used[label] or 'of the preset'}:", flush=True)
        volume_list = volumes(metric, pool, precisions.get(label, "32"))
        results[label] = score(pool, volume_list, settings_used[label])
        for name, row in results[label].items():
            print(f"  {name}: " + ", ".join(f"{k} {v:.2f}" for k, v in row.items()), flush=True)
        if label in args.tune:
            # from the weight's own settings (the preset's where it has none), judged against them
            best, best_rows, tried = tune(pool, volume_list, settings_used[label], print, SEARCHES[args.search])
            for name in best_rows:
                best_rows[name].update({k: v for k, v in results[label][name].items() if k.startswith("wta_")})
            keep, why = verdict(best_rows, results[label], columns=("pipeline_all",), settings=True)
            tuned[label] = {"best": best, "kept": keep, "why": why, "tried": tried, "search": args.search}
            if settings_used[label]:
                results[f"{label} (preset)"] = score(pool, volume_list, {})
            results[f"{label} (tuned)"] = best_rows
            print(f"{label}: tuned settings {best}: {'kept' if keep else 'not kept'} ({why})", flush=True)
        del volume_list
    for name, members in recipes.items():
        results[name] = seed_mean(results, members)
    text = table(f"validation pool {args.pool}: {facts}", pool, results)
    if pool.left_out:
        text += "\nLeft out (GT does not fit its images): " + ", ".join(name for name, _ in pool.left_out) + "\n"
    for label, seen in shared.items():
        text += (
            f"\nTraining images of {label} (its model card) showing a pool image: "
            + ("; ".join(f"{a} (= {b})" for a, b in seen) if seen else "none")
            + ".\n"
        )
    if args.against is not None:
        text += f"\nThe rule (docs/selection.md) against {args.against}:\n\n"
        for label in results:
            if label != args.against:
                seeds = len(recipes.get(label, [None]))
                keep, why = verdict(results[label], results[args.against], seeds=seeds)
                text += f"- {label}: {'passes rule 1' if keep else 'does not replace it'} ({why})\n"
    presets = sorted({p["preset"] for p in pool.pairs})
    for label, found in tuned.items():
        text += (
            f"\nTuned pipeline settings of {label}: {json.dumps(found['best'])}, "
            f"{'kept' if found['kept'] else 'not kept'} against the preset's ({found['why']}); "
            f"as zoo.PIPELINE_SETTINGS stores them: {json.dumps(stored_settings(found['best'], presets))}.\n"
        )
    out = args.out / datetime.now().strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=False)
    record = {
        "pool": args.pool,
        "machine": facts,
        "candidates": candidates,
        "settings": settings_used,
        "precision": precisions,
        "baselines": {p["name"]: p["baselines"] for p in pool.pairs},
        "results": results,
        "tuned": tuned,
        "left_out": pool.left_out,
        "shared": shared,
        "seeds": recipes,
    }
    (out / "pool.json").write_text(json.dumps(record, indent=2))
    (out / "pool.md").write_text(text)
    print(text)
    print("written to", out)


if __name__ == "__main__":
    main()
