"""Reproduce the paper's comparisons on the real pairs of ``SSDM_DATA_ROOT`` with a fixed CPU budget per row.

    SSDM_DATA_ROOT=../shared/data PYTHONPATH=. python benchmarks/reproduce.py --minutes 4

For every row of ``configs/experiments/*.yaml`` it runs ``ssdm fit`` for the budget, then measures the WTA
error (bad-3, mean over the images of each set, non-occluded pixels: the dataset's mask, else derived from
a dense GT) of the trained mccnn_fst on every test set, next to the untrained network and the AD and Census
baselines on the same pixels. It prints the paper's tables as Markdown (Table 1: strategies; Table 2:
semi-supervised vs supervised vs AD / Census; Table 4: across datasets) and writes them, with
``results.json``, a figure (the similarity matrix of one line before and after training, and WTA / pipeline
disparity maps of one pair) and optionally the pretrained weights (``--export-weights``) into a new folder under ``--out``.

``--from-run DIR`` trains nothing: it scores the checkpoints of an earlier run folder again with today's
evaluation (its steps, budget and machine are taken from that folder's ``results.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path

import numpy as np
import torch

import datamodules
import zoo
from ssdm_lightning.training.comparison import evaluate_wta
from ssdm_lightning.training.module import metric_from_checkpoint

REPO = Path(__file__).resolve().parents[1]

# training rows: experiment YAML -> (table label, the test sets it is evaluated on)
KITTI_TESTS = ("kitti2012", "kitti2015", "middlebury_v2", "motorcycle")
ROWS = {
    "kitti2012_mil": ("MIL", KITTI_TESTS[:1]),
    "kitti2012_contrastive": ("CONTRASTIVE", KITTI_TESTS[:1]),
    "kitti2012_mil_contrastive": ("MIL-CONTRASTIVE", KITTI_TESTS[:1]),
    "kitti2012_contrastive_dp": ("CONTRASTIVE-DP", KITTI_TESTS),
    "kitti2012_supervised": ("supervised MC-CNN fst", KITTI_TESTS[:1]),
    "kitti2015_mil": ("MIL", ("kitti2015",)),
    "kitti2015_contrastive": ("CONTRASTIVE", ("kitti2015",)),
    "kitti2015_mil_contrastive": ("MIL-CONTRASTIVE", ("kitti2015",)),
    "kitti2015_contrastive_dp": ("CONTRASTIVE-DP", ("kitti2015",)),
    "kitti2015_supervised": ("supervised MC-CNN fst", ("kitti2015",)),
    "middlebury_contrastive_dp": (
        "CONTRASTIVE-DP (Middlebury)",
        ("middlebury_v2", "motorcycle", "kitti2012", "kitti2015"),
    ),
    "eth3d_contrastive_dp": ("CONTRASTIVE-DP (ETH3D)", ("middlebury_v2", "motorcycle", "kitti2012", "kitti2015")),
    # disjoint rows: trained on unlabelled pairs that include no test image (configs/data/mixture_*.yaml)
    "kitti_disjoint_mil": ("MIL", ("kitti2012", "kitti2015")),
    "kitti_disjoint_contrastive": ("CONTRASTIVE", ("kitti2012", "kitti2015")),
    "kitti_disjoint_mil_contrastive": ("MIL-CONTRASTIVE", ("kitti2012", "kitti2015")),
    # the row behind the shipped mccnn_fst_kitti_9x9 (mccnn_fst_kitti until 2026-12-23): its card also gives the indoor sets
    "kitti_disjoint_contrastive_dp": ("CONTRASTIVE-DP", ("kitti2012", "kitti2015", "middlebury_v2", "motorcycle")),
    # KITTI too: the one labelled set that neither Middlebury network saw, to compare them on
    "middlebury_disjoint_contrastive_dp": (
        "CONTRASTIVE-DP (indoor, unseen)",
        ("middlebury_v2", "motorcycle", "kitti2012", "kitti2015"),
    ),
}
# the shipped weights each training row may be exported as
EXPORTS = {
    "kitti2012_contrastive_dp": "mccnn_fst_kitti_9x9",
    "kitti_disjoint_contrastive_dp": "mccnn_fst_kitti_9x9",
    "middlebury_contrastive_dp": "mccnn_fst_mb",
    "middlebury_disjoint_contrastive_dp": "mccnn_fst_mb",
}
# the paper's KITTI 2012 WTA errors (Tables 1 and 2), for reference
PAPER = {
    "untrained": 42.01,
    "MIL": 18.45,
    "CONTRASTIVE": 17.63,
    "MIL-CONTRASTIVE": 16.12,
    "CONTRASTIVE-DP": 14.61,
    "supervised MC-CNN fst": 15.44,
    "AD 9x9": 32.36,
    "Census 9x9": 53.52,
}


def test_set(name: str, data_root: Path, strip_height: int) -> datamodules.StereoDataModule | None:
    """The datamodule of a test set, or None where its files are absent (reported as skipped)."""
    specs = {
        "kitti2012": ("kitti2012", {"root": str(data_root / "kitti2012")}),
        "kitti2015": ("kitti2015", {"root": str(data_root / "kitti2015")}),
        "middlebury_v2": ("middlebury", {"root": str(data_root / "middlebury" / "v2")}),
        "motorcycle": ("motorcycle", {}),
    }
    registry_name, kwargs = specs[name]
    dm = datamodules.get_datamodule(registry_name, strip_height=strip_height, **kwargs)
    try:
        dm.setup("test")
    except FileNotFoundError as err:
        print(f"  skipping test set {name}: {err}")
        return None
    return dm


def wta_row(metric: zoo.StereoMetric, sets: dict[str, datamodules.StereoDataModule]) -> dict[str, float]:
    with torch.inference_mode():
        return {name: evaluate_wta(metric, dm.test_dataloader()) for name, dm in sets.items()}


def row_root(row: str, data_root: Path) -> Path:
    """The ``--data.root`` of a row: the data root itself for the mixtures, else its dataset's folder
    (kitti2012, kitti2015, middlebury or eth3d)."""
    return data_root if "_disjoint_" in row else data_root / row.split("_")[0]


def training_images(row: str, data_root: Path) -> list[str]:
    """Every training pair of a row, from its config (no training): its left image's path under ``data_root``
    (pair names alone repeat across the members of a mixture), else its name."""
    from ssdm_lightning.cli.command import build_cli

    config = REPO / "configs" / "experiments" / f"{row}.yaml"
    cli = build_cli(
        ["--config", str(config), "--data.root", str(row_root(row, data_root)), "--trainer.logger", "false"], run=False
    )
    cli.datamodule.setup("fit")
    root = data_root.resolve()
    images = []
    for pair in cli.datamodule.pairs("train"):
        files = getattr(pair, "files", ())
        left = Path(files[0]).resolve() if files else None
        images.append(str(left.relative_to(root)) if left is not None and left.is_relative_to(root) else pair.name)
    return images


def train(
    row: str,
    data_root: Path,
    minutes: float,
    out: Path,
    precision: str = "32",
    seed: int = 0,
    settings: Sequence[str] = (),
) -> tuple[Path, dict]:
    """``ssdm fit`` of one experiment YAML for the budget (``settings``: ``KEY=VALUE`` given to it as
    ``--KEY VALUE``, after the YAML); returns its last checkpoint and facts."""
    config = REPO / "configs" / "experiments" / f"{row}.yaml"
    budget = time.strftime("%H:%M:%S", time.gmtime(minutes * 60))
    args = [
        sys.executable,
        "-m",
        "ssdm_lightning.cli.command",
        "fit",
        "--config",
        str(config),
        "--data.root",
        str(row_root(row, data_root)),
        "--trainer.max_time",
        f"{int(minutes // 1440):02d}:{budget}",
        "--trainer.precision",
        precision,
        "--seed_everything",
        str(seed),
        "--data.seed",
        str(seed),
        "--trainer.enable_progress_bar",
        "false",
        "--trainer.logger.init_args.save_dir",
        str(out / "runs"),
        "--trainer.logger.init_args.name",
        row,
    ]
    for setting in settings:
        key, _, value = setting.partition("=")
        args += [f"--{key}", value]
    start = time.time()
    proc = subprocess.run(args, cwd=out, env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True, text=True)
    (out / f"{row}.log").write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        raise RuntimeError(f"training {row} failed; see {out / f'{row}.log'}")
    ckpt = max((out / "runs" / row).glob("version_*/checkpoints/last.ckpt"), key=lambda p: p.stat().st_mtime)
    state = torch.load(ckpt, map_location="cpu", weights_only=True)
    trained_on = [line.split("train: ", 1)[1] for line in proc.stdout.splitlines() if line.startswith("[ssdm] train: ")]
    return ckpt, {
        "steps": int(state["global_step"]),
        "seconds": round(time.time() - start, 1),
        "hparams": {k: v for k, v in state["hyper_parameters"].items() if not k.startswith("_")},
        "trained_on": trained_on[:1],
        "precision": precision,
        "seed": seed,
    }


def architecture_label(metric: zoo.StereoMetric) -> str:
    """How a model card names a trained metric's architecture and preset."""
    name, skip, preset = zoo.metric_name(metric), getattr(metric, "skip_layer", 0), metric.preset
    if skip:
        side = 2 * skip + 1
        return f"`mccnn_fst_skip`: MC-CNN fst with a {side}x{side} skip descriptor (skip_layer {skip}, {preset} preset)"
    return f"MC-CNN fst ({preset} preset)" if name == "mccnn_fst" else f"`{name}` ({preset} preset)"


def earlier_run(row: str, run: Path) -> tuple[Path, dict, str]:
    """The last checkpoint, the facts and the machine of ``row`` in an earlier reproduce.py folder ``run``."""
    ckpts = sorted((run / "runs" / row).glob("version_*/checkpoints/last.ckpt"), key=lambda p: p.stat().st_mtime)
    results = run / "results.json"
    if not ckpts or not results.is_file():
        raise FileNotFoundError(
            f"{run}: no {row} checkpoint (runs/{row}/version_*/checkpoints/last.ckpt) "
            "or no results.json: not a reproduce.py folder holding that row"
        )
    earlier = json.loads(results.read_text())
    facts = earlier["rows"].get(row)
    if facts is None:
        raise FileNotFoundError(f"{results}: has no row {row}")
    kept = {k: facts[k] for k in ("steps", "seconds", "hparams", "trained_on")}
    kept.update(minutes=facts.get("minutes", earlier["minutes_per_row"]), from_run=str(run))
    return ckpts[-1], kept, earlier["machine"]


def lr_drop_settings(hparams: dict) -> list[str]:
    """The ``--set`` settings that give a row's learning-rate drop (none for a constant rate); a checkpoint
    with ``lr_drop_at`` also holds ``lr_drop_factor`` (both came in one release)."""
    if hparams.get("lr_drop_at") is None:
        return []
    return [f"model.lr_drop_at={hparams['lr_drop_at']:g}", f"model.lr_drop_factor={hparams['lr_drop_factor']:g}"]


def lr_text(hparams: dict) -> str:
    """``0.001`` or ``0.001, x0.1 from 0.8 of the budget``."""
    if hparams.get("lr_drop_at") is None:
        return f"{hparams['lr']}"
    return f"{hparams['lr']}, x{hparams['lr_drop_factor']:g} from {hparams['lr_drop_at']:g} of the budget"


def strategy_label(strategy: str | dict) -> str:
    """The strategy of a row's hyper-parameters as a name (``contrastive_dp``), its arguments away from the
    defaults after it; a checkpoint keeps ``class_path`` / ``init_args`` (earlier ones, a name)."""
    from ssdm_lightning.strategies import build_strategy, strategy_config, strategy_name

    if isinstance(strategy, str):
        return strategy
    built = build_strategy(strategy)
    defaults = strategy_config(type(built)())["init_args"]
    changed = {k: v for k, v in strategy_config(built)["init_args"].items() if defaults.get(k) != v}
    return strategy_name(built) + "".join(f", {k}={v}" for k, v in changed.items())


def baseline_header(entry: dict) -> list[str]:
    """``AD 9x9``, ``Census 9x9``; ``AD 11x11 / 9x9``... where the preset's window is not 9x9."""
    window = entry["window"]
    sizes = "9x9" if window == 9 else f"{window}x{window} / 9x9"
    return [f"AD {sizes}", f"Census {sizes}"]


def baseline_cells(entry: dict, name: str) -> list[str]:
    base = entry["baselines"]
    if entry["window"] == 9:
        return [fmt(base["ad"][name]), fmt(base["census"][name])]
    return [f"{fmt(base[b][name])} / {fmt(base[f'{b}_9x9'][name])}" for b in ("ad", "census")]


def markdown(title: str, header: list[str], rows: list[list[str]]) -> str:
    lines = [f"**{title}**", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def fmt(value: float | None) -> str:
    return "—" if value is None or value != value else f"{value:.2f}"


def figure(before: zoo.StereoMetric, after: zoo.StereoMetric, dm: datamodules.StereoDataModule, out: Path) -> Path:
    """The paper's figure: one line's similarity matrix before / after training with its DP path, and the
    WTA and pipeline disparity maps of the pair after training."""
    import cv2

    from ssdm_lightning.outputs.writers import colorize_disparity
    from ssdm_lightning.pipeline import load_pipeline_config, run_pipeline
    from ssdm_lightning.strategies import max_mean_path
    from ssdm_lightning.training.callbacks import similarity_image

    sample = next(iter(dm.test_dataloader()))
    left, right = sample["left"], sample["right"]  # (1, 1, H, W)
    max_disparity = int(sample["max_disparity"].reshape(-1)[0])
    row = left.shape[2] // 2
    half = before.receptive_field // 2
    panels = []
    with torch.inference_mode():
        for metric in (before, after):
            strip_l = left[:, :, row - half : row + half + 1]
            strip_r = right[:, :, row - half : row + half + 1]
            band = metric.line_similarity(strip_l, strip_r, max_disparity)
            x0, x1 = 300, 556  # a 256-pixel window of the line keeps the matrix legible
            window = band[:, x0:x1].clone()
            window[:, torch.arange(x1 - x0)[:, None] < torch.arange(max_disparity + 1)[None, :]] = float("-inf")
            image = similarity_image(window[0], max_mean_path(window)[0])
            panels.append((image.permute(1, 2, 0).numpy()[..., ::-1] * 255).astype(np.uint8))
        volume = after.cost_volume(left, right, max_disparity)
        wta = volume.argmax(1).float()
        pipe = run_pipeline(volume, None, left, right, load_pipeline_config("kitti2012"))
    valid = np.ones(wta.shape[1:], dtype=bool)
    # colours span the scene's disparities (99th percentile of the pipeline's), not the whole search range
    top = float(np.percentile(pipe[0].numpy(), 99))
    maps = [colorize_disparity(d[0].numpy(), valid, top) for d in (wta, pipe)]
    height = 256
    row_img = np.concatenate([cv2.resize(p, (height, height), interpolation=cv2.INTER_NEAREST) for p in panels], axis=1)
    scale = (row_img.shape[1]) / maps[0].shape[1]
    maps = [cv2.resize(m, (row_img.shape[1], int(m.shape[0] * scale))) for m in maps]
    canvas = np.concatenate([row_img, *maps], axis=0)
    path = out / "figure.png"
    cv2.imwrite(str(path), canvas)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data-root", default=os.environ.get("SSDM_DATA_ROOT"))
    parser.add_argument("--minutes", type=float, default=4.0, help="training budget per row")
    parser.add_argument("--rows", nargs="*", default=list(ROWS), choices=list(ROWS))
    parser.add_argument("--out", default="runs/reproduce")
    parser.add_argument("--export-weights", action="store_true", help="write zoo/weights/*.pt and model cards")
    parser.add_argument(
        "--from-run",
        nargs="*",
        default=[],
        metavar="DIR",
        help="score the checkpoints of earlier run folders again instead of training",
    )
    parser.add_argument(
        "--figure-only", action="store_true", help="only draw the figure, from the shipped mccnn_fst_kitti_9x9 weights"
    )
    parser.add_argument(
        "--precision",
        default="auto",
        help="trainer precision: auto (bf16-mixed on a CPU with native bf16, else 32), 32, bf16-mixed",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed_everything and the line sampler's seed")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a setting for every trained row, after its YAML (model.lr_drop_at=0.8); repeatable",
    )
    opts = parser.parse_args()
    if not opts.data_root or not Path(opts.data_root).is_dir():
        sys.exit("reproduce.py: set SSDM_DATA_ROOT (or --data-root) to the folder of real data, e.g. ../shared/data")
    data_root = Path(opts.data_root).resolve()
    out = Path(opts.out).resolve() / datetime.now().strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=False)  # a new folder: earlier results are never overwritten
    torch.manual_seed(0)
    if opts.figure_only:
        untrained = zoo.get_model("mccnn_fst").eval()
        print(
            "figure:",
            figure(untrained, zoo.pretrained("mccnn_fst_kitti_9x9"), test_set("kitti2012", data_root, 9), out),
        )
        return

    from ssdm_lightning.system.hardware import cpu_has_native_bf16, cpu_model

    precision = opts.precision
    if precision == "auto":
        precision = "bf16-mixed" if cpu_has_native_bf16() else "32"
    results: dict = {
        "machine": f"{cpu_model()} ({platform.machine()}), {os.cpu_count()} cores, python "
        f"{platform.python_version()}, torch {torch.__version__}",
        "rows": {},
    }
    ckpts = {}
    for row in opts.rows:
        if opts.from_run:
            runs = [Path(d).resolve() for d in opts.from_run if (Path(d) / "runs" / row).is_dir()]
            if not runs:
                sys.exit(f"reproduce.py: no folder of --from-run {opts.from_run} holds a {row} run")
            ckpts[row], facts, results["machine"] = earlier_run(row, runs[0])
            print(f"{row}: checkpoint of {runs[0]} ({facts['steps']} steps)", flush=True)
        else:
            print(f"training {row} for {opts.minutes} min ...", flush=True)
            ckpts[row], facts = train(row, data_root, opts.minutes, out, precision, opts.seed, opts.set)
            facts["minutes"] = opts.minutes
            print(f"  {facts['steps']} steps in {facts['seconds']} s", flush=True)
        results["rows"][row] = facts

    cache: dict[tuple[str, int], datamodules.StereoDataModule | None] = {}
    baselines: dict[tuple[str, str], float] = {}
    for row in opts.rows:
        label, tests = ROWS[row]
        trained = metric_from_checkpoint(ckpts[row])
        rf = trained.receptive_field
        sets = {}
        for name in tests:
            if (name, rf) not in cache:
                cache[name, rf] = test_set(name, data_root, rf)
            if cache[name, rf] is not None:
                sets[name] = cache[name, rf]
        preset = results["rows"][row]["hparams"]["preset"]
        torch.manual_seed(0)
        # the trained row's own architecture at its seed-0 initialisation (a skip net has more maps)
        untrained = zoo.build_metric(zoo.metric_spec(trained), preset).eval()
        entry = results["rows"][row]
        entry["label"] = label
        entry["tested_on"] = {name: [p.name for p in dm.pairs("test")] for name, dm in sets.items()}
        entry["wta"] = wta_row(trained, sets)
        # AD and Census with the preset's window, and with 9x9, the window the targets and the paper's Table 2 use;
        # each is measured once per window and test set
        entry["baselines"] = {}
        ad = zoo.get_model("ad", preset=preset)
        for base, metric in (
            ("untrained", untrained),
            ("ad", ad),
            ("census", zoo.get_model("census", preset=preset)),
            ("ad_9x9", zoo.get_model("ad", preset="kitti")),
            ("census_9x9", zoo.get_model("census", preset="kitti")),
        ):
            kind = f"untrained_{preset}" if base == "untrained" else f"{base.split('_')[0]}_{metric.window}"
            for name in sets:
                if (kind, name) not in baselines:
                    baselines[kind, name] = wta_row(metric, {name: sets[name]})[name]
            entry["baselines"][base] = {name: baselines[kind, name] for name in sets}
        entry["window"] = ad.window
        print(f"  {label}: {entry['wta']}", flush=True)

    budgets = sorted({results["rows"][r]["minutes"] for r in opts.rows})
    results["minutes_per_row"] = budgets[0] if len(budgets) == 1 else budgets
    budget = " or ".join(f"{m:g}" for m in budgets)
    tables = [
        f"Machine: {results['machine']}; budget {budget} min of CPU training per row; WTA error in % "
        "(bad-3, mean over images, non-occluded pixels: the dataset's mask, else derived from its GT "
        "where the GT is dense, as Motorcycle's).\n"
    ]
    for dataset, title, paper in (("kitti2012", "KITTI 2012", PAPER), ("kitti2015", "KITTI 2015", {})):
        rows = [r for r in opts.rows if r.startswith(f"{dataset}_")]
        if not rows:
            continue
        base = results["rows"][rows[0]]["baselines"]
        images = ", ".join(results["rows"][rows[0]]["tested_on"].get(dataset, []))
        body = [["untrained", "—", fmt(base["untrained"].get(dataset)), fmt(paper.get("untrained"))]]
        body += [
            [
                results["rows"][r]["label"],
                str(results["rows"][r]["steps"]),
                fmt(results["rows"][r]["wta"].get(dataset)),
                fmt(paper.get(results["rows"][r]["label"])),
            ]
            for r in rows
        ]
        body += [
            ["AD 9x9", "—", fmt(base["ad_9x9"].get(dataset)), fmt(paper.get("AD 9x9"))],
            ["Census 9x9", "—", fmt(base["census_9x9"].get(dataset)), fmt(paper.get("Census 9x9"))],
        ]
        tables.append(
            markdown(
                f"Tables 1 and 2: {title}, trained and tested on {images}",
                ["method", "steps", "ours", "paper (389 images, GPU)" if paper else "paper"],
                body,
            )
        )
    for prefix, title in (("kitti_disjoint_", "KITTI"), ("middlebury_disjoint_", "Middlebury")):
        rows = [r for r in opts.rows if r.startswith(prefix)]
        if not rows:
            continue
        first = results["rows"][rows[0]]
        tests = list(first["wta"])
        base = first["baselines"]
        body = [["untrained", "—", *(fmt(base["untrained"].get(t)) for t in tests)]]
        body += [
            [
                results["rows"][r]["label"],
                str(results["rows"][r]["steps"]),
                *(fmt(results["rows"][r]["wta"].get(t)) for t in tests),
            ]
            for r in rows
        ]
        body += [
            [
                f"{b.split('_')[0].upper() if b.startswith('ad') else 'Census'} 9x9",
                "—",
                *(fmt(base[b].get(t)) for t in tests),
            ]
            for b in ("ad_9x9", "census_9x9")
        ]
        images = "; ".join(f"{t}: {', '.join(first['tested_on'][t])}" for t in tests)
        tables.append(
            markdown(
                f"{title} on unseen images: trained on {first['trained_on'][0] if first['trained_on'] else rows[0]}; "
                f"tested on {images}",
                ["method", "steps", *tests],
                body,
            )
        )
    cross = [r for r in opts.rows if len(ROWS[r][1]) > 1 and "_disjoint_" not in r]
    for r in cross:
        entry = results["rows"][r]
        body = [
            [
                name,
                fmt(entry["wta"][name]),
                fmt(entry["baselines"]["untrained"][name]),
                *baseline_cells(entry, name),
                ", ".join(entry["tested_on"][name]),
            ]
            for name in entry["wta"]
        ]
        tables.append(
            markdown(
                f"Table 4: {entry['label']} trained on {r.split('_')[0]} ({entry['minutes']:g} min, "
                f"{entry['steps']} steps), tested on",
                ["test set", "trained", "untrained", *baseline_header(entry), "images"],
                body,
            )
        )
    text = "\n".join(tables)
    print(text)
    (out / "tables.md").write_text(text)
    (out / "results.json").write_text(json.dumps(results, indent=2, default=str))

    if "kitti2012_contrastive_dp" in ckpts and cache.get(("kitti2012", 9)) is not None:
        torch.manual_seed(0)
        print(
            "figure:",
            figure(
                zoo.get_model("mccnn_fst").eval(),
                metric_from_checkpoint(ckpts["kitti2012_contrastive_dp"]),
                cache["kitti2012", 9],
                out,
            ),
        )
    if opts.export_weights:
        chosen: dict[str, str] = {}
        for row, name in EXPORTS.items():
            if row not in ckpts:
                continue
            if name in chosen:
                sys.exit(
                    f"reproduce.py: --export-weights: rows {chosen[name]} and {row} would both write {name}; run one"
                )
            chosen[name] = row
        for name, row in chosen.items():
            target = REPO / "zoo" / "weights"
            exported = metric_from_checkpoint(ckpts[row])
            torch.save(exported.state_dict(), target / f"{name}.pt")
            entry = results["rows"][row]
            settings = lr_drop_settings(entry["hparams"])
            card = [
                f"# {name}",
                "",
                f"{architecture_label(exported)} trained by ssdm's "
                f"`{strategy_label(entry['hparams']['strategy'])}` strategy, without ground truth, for {entry['steps']} steps "
                f"({entry['minutes']:g} min on {results['machine']}), lr {lr_text(entry['hparams'])}, seed 0.",
                "",
                f"Trained on: {'; '.join(entry['trained_on']) or row}.",
                "",
                f"Every training image ({len(images := training_images(row, data_root))}): {', '.join(images)}.",
                "",
                f"Precision: {entry.get('precision', '32')}; block height, lines per batch and pairs per batch as "
                f"`configs/experiments/{row}.yaml`.",
                "",
                "WTA error (%, bad-3):",
                "",
            ]
            card += [
                f"- {k}: {fmt(v)} (untrained {fmt(entry['baselines']['untrained'][k])}, "
                + ", ".join(f"{h} {c}" for h, c in zip(baseline_header(entry), baseline_cells(entry, k)))
                + f") on {', '.join(entry['tested_on'][k])}"
                for k, v in entry["wta"].items()
            ]
            card += [
                "",
                "Training never reads GT. "
                + (
                    "No test image is among the training images (disjoint: the test pairs were never seen)."
                    if "_disjoint_" in row
                    else "A test pair that is also a training pair was seen without its GT (transductive, as the "
                    "paper's own evaluation on its training images)."
                ),
                "",
                f"Reproduce: `SSDM_DATA_ROOT=../shared/data python benchmarks/reproduce.py --rows {row} "
                f"--minutes {entry['minutes']:g}{''.join(f' --set {s}' for s in settings)} --export-weights`.",
            ]
            (target / f"{name}.md").write_text("\n".join(card) + "\n")
            print("exported", target / f"{name}.pt")
    print("results in", out)


if __name__ == "__main__":
    main()
