"""Scores a trained metric on test pairs it never saw: WTA and pipeline error beside AD 9x9, Census 9x9 and
OpenCV SGBM on the same pixels, with the training and the test images named.

    SSDM_DATA_ROOT=../shared/data python benchmarks/disjoint.py \\
        --config configs/experiments/kitti_disjoint_contrastive_dp.yaml --weights runs/.../last.ckpt

``--config`` is the experiment the metric was trained with (its datamodule, a mixture with ``evaluate``
members, gives the training pairs and the test pairs); ``--weights`` an ``ssdm fit`` checkpoint or
``pretrained:NAME``. Every number is bad-3 % on the non-occluded GT pixels (all GT pixels for KITTI, whose
``disp_noc`` is absent here), the mean over the test pairs and per pair. The pipeline is MC-CNN fst's
post-processing preset of each pair's dataset (``kitti2012``, ``kitti2015``, ``middlebury``); SGBM as in
``bench_pipeline.py`` (blockSize 5, P1 8·25, P2 32·25; invalid outputs count as errors). The last columns
split the trained WTA and the AD 9x9 errors (``disjoint.json`` holds Census's too): the part within 5 px of a GT depth edge
(:func:`ssdm_lightning.evaluation.metrics.discontinuity_band`), where a window that straddles two depths errs whatever
its metric, in points of the same bad-3 %. ``--asw`` adds the WTA of every metric after adaptive support
weights (:func:`ssdm_lightning.pipeline.adaptive_support`, the pipeline's defaults: radius 8, colour 0.2,
distance 17.5), which do not straddle depth edges the way a fixed window does, and the pipeline run on the
trained metric's aggregated volume. ``--pool R [R ...]`` adds the trained metric's WTA with its descriptors
pooled over a ``(2R + 1)^2`` window with colour-likeness weights in their own image (``zoo.bilateral_pool``,
an MC-CNN fst's ``pool_radius``: the same weights, no training), and its part within 5 px of a GT edge;
``--guide G [G ...]`` likewise with the tower's convolutions guided by the image at colour scale ``G``
(``guide_gamma``; 0: the plain convolutions of a metric trained guided). ``--shift R`` adds the trained and the
AD 9x9 WTA after shiftable windows of radius ``R`` (:func:`ssdm_lightning.pipeline.shiftable_windows`: each
similarity the best of its neighbours' within ``R`` at the same disparity) and the pipeline run after them
(with ``--asw`` too: shiftable windows, then adaptive support weights, then the pipeline).
Writes ``disjoint.json`` and ``disjoint.md`` into ``--out`` (a new folder).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
from datetime import datetime
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parent.parent


def _bench_pipeline():
    spec = importlib.util.spec_from_file_location("bench_pipeline", REPO / "benchmarks" / "bench_pipeline.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def pipeline_preset(name: str) -> str:
    return "kitti2015" if "kitti2015" in name else "kitti2012" if "kitti" in name else "middlebury"


def load_metric(weights: str):
    import zoo
    from ssdm_lightning.training.module import metric_from_checkpoint

    if weights.startswith("pretrained:"):
        return zoo.pretrained(weights.split(":", 1)[1]).eval()
    return metric_from_checkpoint(weights)


def card_training_images(weights: str) -> list[str] | None:
    """The left images a shipped metric's model card names as its training images (paths under the data root,
    the card's "Every training image (N): a, b, ..." line), or None for a checkpoint, or a card without the line."""
    import zoo

    if not weights.startswith("pretrained:"):
        return None
    for line in zoo.model_card(weights.split(":", 1)[1]).splitlines():
        if line.startswith("Every training image ("):
            return [path.strip() for path in line.partition("): ")[2].rstrip(".").split(", ") if path.strip()]
    return None


class _ImageOnly:
    """A training image named by a model card, as :func:`datamodules.mixture.shared_indices` reads pairs."""

    def __init__(self, path: Path, name: str) -> None:
        self.files, self.name = (str(path),), name

    def load(self):
        from datamodules.formats import read_image
        from datamodules.pairs import to_gray

        return argparse.Namespace(left=to_gray(read_image(self.files[0]), self.files[0]))


def weights_shared(images: list[str], tests: list, data_root: str) -> tuple[list[tuple[str, str]], list[str]]:
    """``(training image, test pair)`` for every test pair whose left image is one of the weights' own training
    images (the same file, or the same picture stored otherwise: :func:`~datamodules.mixture.shared_indices`), and
    the images not found under ``data_root`` (not checked)."""
    from datamodules.mixture import shared_indices

    found, missing = [], []
    for image in images:
        path = Path(data_root) / image
        if path.is_file():
            found.append(_ImageOnly(path, image))
        else:
            missing.append(image)
    return [(found[k].name, tests[t].name) for t, k in shared_indices(found, tests, every=True)], missing


def add_experiment_arguments(parser: argparse.ArgumentParser) -> None:
    """``--config``, ``--weights`` and ``--data-root``: what :func:`experiment_datamodule` and
    :func:`load_metric` read."""
    parser.add_argument("--config", required=True)
    parser.add_argument("--weights", required=True, help="an ssdm fit checkpoint or pretrained:NAME")
    parser.add_argument("--data-root", default=os.environ.get("SSDM_DATA_ROOT"))


def experiment_datamodule(config: str, data_root: str | None, script: str, stages: tuple[str, ...]):
    """The datamodule of an experiment config on the real data at ``data_root``, set up for ``stages``; exits
    with one line naming ``script`` where the data root is unset or missing."""
    if not data_root or not Path(data_root).is_dir():
        sys.exit(f"{script}: set SSDM_DATA_ROOT (or --data-root) to the folder of real data")
    from ssdm_lightning.cli.command import build_cli

    cli = build_cli(
        ["--config", config, "--data.root", str(Path(data_root).resolve()), "--trainer.logger", "false"], run=False
    )
    for stage in stages:
        cli.datamodule.setup(stage)
    return cli.datamodule


def pair_inputs(pair):
    """A loaded test pair's GT ``(H, W)``, non-occluded GT mask, GT edge band (within 5 px of a depth edge,
    where any window fattens the foreground) and normalised images ``(1, 1, H, W)``."""
    from datamodules.pairs import normalize_image
    from ssdm_lightning.evaluation.metrics import discontinuity_band

    band = discontinuity_band(torch.from_numpy(pair.disparity)[None], torch.from_numpy(pair.valid)[None])[0].numpy()
    left = torch.from_numpy(normalize_image(pair.left))[None, None]
    right = torch.from_numpy(normalize_image(pair.right))[None, None]
    return pair.disparity, pair.nonocc & pair.valid, band, left, right


def write_result(result: dict, text: str, out: Path, name: str) -> None:
    """``NAME.json`` and ``NAME.md`` into a new dated folder of ``out``, the table printed."""
    out = out / datetime.now().strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=False)
    (out / f"{name}.json").write_text(json.dumps(result, indent=2))
    (out / f"{name}.md").write_text(text)
    print(text)
    print("written to", out)


def same_weights(metric, option: str, **settings):
    """The same MC-CNN fst weights with other weightless tower settings (``pool_radius``, ``guide_gamma``);
    exits with one line naming ``option`` for another metric."""
    import zoo

    if not hasattr(metric, "pool_radius"):
        sys.exit(f"disjoint.py: {option} needs an MC-CNN fst metric, got {type(metric).__name__}")
    config = zoo.metric_config(metric)
    config["init_args"].update(settings)
    variant = zoo.build_metric(config)
    variant.load_state_dict(metric.state_dict())
    return variant.eval()


def pooled_metric(metric, radius: int):
    """The same MC-CNN fst weights with descriptor pooling of ``radius`` (``zoo.MCCNNFst``'s ``pool_radius``)."""
    return same_weights(metric, "--pool", pool_radius=radius)


def guided_metric(metric, gamma: float):
    """The same MC-CNN fst weights with guided convolutions of scale ``gamma`` (0: plain; ``guide_gamma``)."""
    return same_weights(metric, "--guide", guide_gamma=gamma)


def variant_columns(result: dict) -> list[tuple[str, str, str]]:
    """The ``(column, heading, short name)`` of each ``--pool`` radius and ``--guide`` scale of a result."""
    return [(f"wta_pool{r}", f"descriptors pooled r{r}", f"pooled r{r}") for r in result.get("pool", [])] + [
        (f"wta_guide{g:g}", f"guided convolutions {g:g}", f"guided {g:g}") for g in result.get("guide", [])
    ]


def score(
    metric,
    datamodule,
    bench,
    asw: bool = False,
    pool: tuple[int, ...] = (),
    guide: tuple[float, ...] = (),
    shift: int = 0,
) -> dict:
    """Per test pair: WTA, pipeline, AD 9x9, Census 9x9 and SGBM bad-3 % on the pair's non-occluded GT pixels."""
    import zoo
    from ssdm_lightning.evaluation.metrics import wta_disparity
    from ssdm_lightning.pipeline import (
        PipelineConfig,
        PipelineWorkspace,
        adaptive_support,
        load_pipeline_config,
        run_pipeline,
        shiftable_windows,
    )

    baselines = {"ad": zoo.get_model("ad", preset="kitti"), "census": zoo.get_model("census", preset="kitti")}
    defaults = PipelineConfig()  # the pipeline's adaptive-support settings
    support = (defaults.asw_radius, defaults.asw_gamma_color, defaults.asw_gamma_distance)
    workspace = PipelineWorkspace()
    variants = {f"wta_pool{r}": pooled_metric(metric, r) for r in pool}
    variants.update({f"wta_guide{g:g}": guided_metric(metric, g) for g in guide})
    rows = {}
    for pair in datamodule.pairs("test"):
        pair = pair.load()
        gt, mask, band, left, right = pair_inputs(pair)
        d = pair.max_disparity

        def error(disparity: np.ndarray, where: np.ndarray | None = None) -> float:
            bad = (np.abs(disparity - gt) > 3.0) & mask
            return 100.0 * float((bad if where is None else bad & where).sum() / mask.sum())

        def error_all(disparity: np.ndarray) -> float:  # every GT pixel, occluded ones included
            return 100.0 * float(((np.abs(disparity - gt) > 3.0) & pair.valid).sum() / pair.valid.sum())

        with torch.inference_mode():
            volume = metric.cost_volume(left, right, d)
            wta = wta_disparity(volume)[0].numpy()
            row = {"wta": error(wta), "wta_edges": error(wta, band), "wta_all": error_all(wta)}
            for column, variant in variants.items():
                wta_variant = wta_disparity(variant.cost_volume(left, right, d))[0].numpy()
                row[column], row[f"{column}_edges"] = error(wta_variant), error(wta_variant, band)
            config = load_pipeline_config(pipeline_preset(pair.name), similarity="cosine01")
            pipeline_map = run_pipeline(volume, None, left, right, config, workspace)[0].numpy()
            row["pipeline"], row["pipeline_all"] = error(pipeline_map), error_all(pipeline_map)
            if asw:
                aggregated = wta_disparity(adaptive_support(volume, left, right, *support))[0].numpy()
                row["wta_asw"], row["wta_asw_edges"] = error(aggregated), error(aggregated, band)
                config_asw = load_pipeline_config(pipeline_preset(pair.name), similarity="cosine01", asw=True)
                row["pipeline_asw"] = error(run_pipeline(volume, None, left, right, config_asw, workspace)[0].numpy())
            if shift:
                shifted = wta_disparity(shiftable_windows(volume, shift))[0].numpy()
                row["wta_shift"], row["wta_shift_edges"] = error(shifted), error(shifted, band)
                preset = pipeline_preset(pair.name)
                config_shift = load_pipeline_config(preset, similarity="cosine01", shift_radius=shift)
                shifted_map = run_pipeline(volume, None, left, right, config_shift, workspace)[0].numpy()
                row["pipeline_shift"] = error(shifted_map)
                if asw:
                    config_shift.asw = True
                    row["pipeline_shift_asw"] = error(
                        run_pipeline(volume, None, left, right, config_shift, workspace)[0].numpy()
                    )
            for name, base in baselines.items():
                base_volume = base.cost_volume(left, right, d)
                base_wta = wta_disparity(base_volume)[0].numpy()
                row[f"{name}_9x9"], row[f"{name}_9x9_edges"] = error(base_wta), error(base_wta, band)
                row[f"{name}_9x9_all"] = error_all(base_wta)
                if asw:
                    base_wta = wta_disparity(adaptive_support(base_volume, left, right, *support))[0].numpy()
                    row[f"{name}_9x9_asw"], row[f"{name}_9x9_asw_edges"] = error(base_wta), error(base_wta, band)
                if shift:
                    base_wta = wta_disparity(shiftable_windows(base_volume, shift))[0].numpy()
                    row[f"{name}_9x9_shift"] = error(base_wta)
        sgbm_map = bench.sgbm(pair.left, pair.right, d)
        row["sgbm"], row["sgbm_all"] = error(sgbm_map), error_all(sgbm_map)
        rows[pair.name] = row
        print(f"  {pair.name}: " + ", ".join(f"{k} {v:.2f}" for k, v in row.items()), flush=True)
    workspace.clear()
    return rows


def table(result: dict) -> str:
    columns = ["wta", "pipeline", "ad_9x9", "census_9x9", "sgbm", "wta_edges", "ad_9x9_edges"]
    heads = [
        "trained WTA",
        "trained + pipeline",
        "AD 9x9",
        "Census 9x9",
        "OpenCV SGBM",
        "of the WTA: within 5 px of a GT edge",
        "of AD 9x9: within 5 px of a GT edge",
    ]
    ratios = [("wta", "ad_9x9", "WTA / AD")]
    rows = result["pairs"]
    if all("wta_all" in r for r in rows.values()):  # every GT pixel, occluded ones included (the pools' second score)
        columns += ["wta_all", "pipeline_all", "ad_9x9_all", "sgbm_all"]
        heads += [
            "trained WTA, every GT pixel",
            "trained + pipeline, every GT pixel",
            "AD 9x9, every GT pixel",
            "OpenCV SGBM, every GT pixel",
        ]
    if all("wta_asw" in r for r in rows.values()):  # disjoint.py --asw
        columns += ["wta_asw", "ad_9x9_asw", "census_9x9_asw", "pipeline_asw", "wta_asw_edges"]
        heads += [
            "trained WTA after ASW",
            "AD 9x9 after ASW",
            "Census 9x9 after ASW",
            "trained + ASW + pipeline",
            "of the WTA after ASW: within 5 px of a GT edge",
        ]
        ratios += [("wta_asw", "ad_9x9", "WTA after ASW / AD"), ("wta_asw", "ad_9x9_asw", "/ AD after ASW")]
    if all("wta_shift" in r for r in rows.values()):  # disjoint.py --shift
        radius = result["shift"]
        columns += ["wta_shift", "wta_shift_edges", "ad_9x9_shift", "census_9x9_shift", "pipeline_shift"]
        heads += [
            f"trained WTA after shiftable windows r{radius}",
            "of it: within 5 px of a GT edge",
            f"AD 9x9 after shiftable windows r{radius}",
            f"Census 9x9 after shiftable windows r{radius}",
            f"trained + shiftable windows r{radius} + pipeline",
        ]
        if all("pipeline_shift_asw" in row for row in rows.values()):
            columns.append("pipeline_shift_asw")
            heads.append(f"trained + shiftable windows r{radius} + ASW + pipeline")
        ratios += [
            ("wta_shift", "ad_9x9", f"WTA after shiftable windows r{radius} / AD"),
            ("wta_shift", "ad_9x9_shift", f"/ AD after shiftable windows r{radius}"),
        ]
    for column, heading, short in variant_columns(result):  # disjoint.py --pool, --guide
        columns += [column, f"{column}_edges"]
        heads += [f"trained WTA, {heading}", "of it: within 5 px of a GT edge"]
        ratios += [(column, "ad_9x9", f"{short} / AD")]
    mean = {c: float(np.mean([r[c] for r in rows.values()])) for c in columns}
    lines = [
        f"**{result['title']}**",
        "",
        (
            f"The config trains on {result['training']}."
            if result.get("weights_training") is not None
            else f"Trained on {result['training']}."
        ),
        f"Tested on {', '.join(rows)}.",
        "",
    ]
    if result.get("weights_training") is not None:  # a shipped metric: its card names what it trained on
        own = result["weights_shared"]
        lines += [
            f"The weights' own training images (model card): {result['weights_training']}; showing a test "
            "image: "
            + ("; ".join(f"{a} (= {b})" for a, b in own) if own else "none")
            + (
                f" ({len(result['weights_unchecked'])} not under the data root, not checked)"
                if result["weights_unchecked"]
                else ""
            )
            + ".",
            "",
        ]
    if result["dropped"]:
        lines += [
            "Left out of training because they show a test image: "
            + "; ".join(f"{a} (= {b})" for a, b in result["dropped"])
            + ".",
            "",
        ]
    lines += [
        "Training images that are also test images: "
        + ("; ".join(f"{a} (= {b})" for a, b in result["shared"]) if result["shared"] else "none")
        + ".",
        "",
    ]
    heads += [head for _, _, head in ratios]
    lines += ["| pair | " + " | ".join(heads) + " |", "|---" * (len(heads) + 1) + "|"]
    for name, r in [*rows.items(), ("mean", mean)]:
        cells = [f"{r[c]:.2f}" for c in columns] + [f"{r[a] / r[b]:.2f}" for a, b, _ in ratios]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_experiment_arguments(parser)
    parser.add_argument("--title", default=None)
    parser.add_argument("--out", type=Path, default=Path("runs/disjoint"))
    parser.add_argument(
        "--asw",
        action="store_true",
        help="also every metric's WTA after adaptive support weights, and the pipeline after them",
    )
    for flag, kind, metavar, variant in (
        ("--pool", int, "R", "descriptors pooled over radius R (zoo.bilateral_pool; R >= 1)"),
        ("--guide", float, "G", "guided convolutions of scale G (guide_gamma; 0: plain)"),
    ):  # a column of the trained WTA for each value
        parser.add_argument(
            flag, type=kind, nargs="+", default=[], metavar=metavar, help=f"also the trained WTA with {variant}"
        )
    parser.add_argument(
        "--shift",
        type=int,
        default=0,
        metavar="R",
        help="also the trained and AD 9x9 WTA after shiftable windows of radius R, and the pipeline "
        "after them (ssdm_lightning.pipeline.shiftable_windows; 0: none)",
    )
    args = parser.parse_args()
    if args.shift < 0:
        parser.error(f"--shift must be >= 0, got {args.shift}")
    if any(r < 1 for r in args.pool):
        parser.error(f"--pool radii must be >= 1, got {args.pool}")
    if any(not np.isfinite(g) or g < 0 for g in args.guide):
        parser.error(f"--guide scales must be finite and >= 0, got {args.guide}")
    datamodule = experiment_datamodule(args.config, args.data_root, "disjoint.py", ("fit", "test"))
    from datamodules import summarize_pairs

    metric = load_metric(args.weights)
    # the config's training pairs are what a run of it trains on; shipped weights may have trained on others
    images = card_training_images(args.weights)
    own, unchecked = weights_shared(images, datamodule.pairs("test"), args.data_root) if images else ([], [])
    result = {
        "title": args.title or f"{Path(args.config).stem}: {args.weights}",
        "config": args.config,
        "weights": args.weights,
        "training": summarize_pairs(datamodule.pairs("train"), shown=60),
        "dropped": getattr(datamodule, "dropped", []),
        "shared": getattr(datamodule, "shared", []),
        "weights_training": None if images is None else f"{len(images)} images",
        "weights_shared": own,
        "weights_unchecked": unchecked,
        "pool": args.pool,
        "guide": args.guide,
        "shift": args.shift,
        "pairs": score(
            metric,
            datamodule,
            _bench_pipeline(),
            asw=args.asw,
            pool=tuple(args.pool),
            guide=tuple(args.guide),
            shift=args.shift,
        ),
    }
    write_result(result, table(result), args.out, "disjoint")


if __name__ == "__main__":
    main()
