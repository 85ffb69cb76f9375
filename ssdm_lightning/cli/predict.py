"""What ``ssdm predict`` adds to the CLI: its options, the writer it installs, and the refusals it makes
before any work (an untrained network, pair names that cannot fill the output layout). Kept out of
:mod:`ssdm_lightning.cli.command` so that the CLI itself stays a thin LightningCLI."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

import zoo
from ssdm_lightning.inference import PredictOptions, band_margin, check_image_size, check_memory, naming_pair
from ssdm_lightning.outputs.geometry import CalibrationError, StereoCalibration, read_calibration
from ssdm_lightning.outputs.writers import FORMATS, LAYOUTS, DisparityWriter, check_writable
from ssdm_lightning.training.module import ConfigurationError
from ssdm_lightning.training.progress import PairsPerSecond

__all__ = ["expand_pretrained", "add_predict_arguments", "install_predict_writer"]


def expand_pretrained(argv: Sequence[str]) -> list[str]:
    """``--model.pretrained NAME`` also sets ``--model.net`` and ``--model.preset`` from the shipped weights
    (inserted right after it, so that they override a config file given before), each unless the command
    line sets it itself (the module then checks that it agrees). Unknown names pass through: the module
    refuses them with the list of valid ones."""
    args = list(argv)
    given = {a.partition("=")[0] for a in args}
    out: list[str] = []
    k = 0
    while k < len(args):
        option, eq, value = args[k].partition("=")
        out.append(args[k])
        if option == "--model.pretrained":
            if not eq and k + 1 < len(args):
                value = args[k + 1]
                out.append(value)
                k += 1
            if value in zoo.PRETRAINED:
                entry = zoo.PRETRAINED[value]
                model_name, kwargs = entry.model, entry.arguments
                for key, setting in (("--model.net", model_name), ("--model.preset", str(kwargs.get("preset")))):
                    if key not in given:
                        out += [key, setting]
        k += 1
    return out


def add_predict_arguments(parser: Any) -> None:
    """The predict options (other subcommands ignore them)."""
    defaults = PredictOptions()
    parser.add_argument(
        "--output_dir",
        type=str | None,
        default=None,
        help="predict: output folder (default: <run folder>/predictions); never a dataset folder",
    )
    parser.add_argument(
        "--output_format",
        type=str,
        default="auto",
        help=f"predict: {', '.join(FORMATS)} (auto: KITTI uint16 PNG for KITTI pairs, else PFM)",
    )
    parser.add_argument(
        "--output_layout",
        type=str,
        default="default",
        help=f"predict: {', '.join(LAYOUTS)}: kitti2012/kitti2015 write disp_0/NNNNNN_10.png, "
        "middlebury <scene>/disp0METHOD.pfm and timeMETHOD.txt",
    )
    parser.add_argument(
        "--output_method", type=str, default="ssdm", help="predict: METHOD in the Middlebury layout's file names"
    )
    parser.add_argument("--save_cost_volume", type=bool, default=False, help="predict: also write N_cost.npy")
    parser.add_argument("--overwrite", type=bool, default=False, help="predict: replace existing outputs")
    parser.add_argument(
        "--skip_existing",
        type=bool,
        default=False,
        help="predict: resume a run that was cut short: leave out the pairs whose every output "
        "exists, predict the others (their files from before the cut are replaced)",
    )
    parser.add_argument(
        "--dense",
        type=bool,
        default=defaults.dense,
        help="predict: fill the left border, occlusions and mismatches for every preset (the "
        "mask tells which); false: the preset's exact MC-CNN output, invalid pixels left out",
    )
    parser.add_argument(
        "--confidence_threshold",
        type=float,
        default=defaults.confidence_threshold,
        help="predict: a pixel is valid when its cost is below this times the best cost more "
        "than 1 px away (and it passes the left-right check)",
    )
    parser.add_argument(
        "--band_rows",
        type=int | None,
        default=defaults.band_rows,
        help="predict: rows per band for images whose similarity volume does not fit in memory "
        "(null: whole images; WTA maps are unchanged, a pipeline's may differ near the "
        "bands' borders)",
    )
    parser.add_argument(
        "--precision",
        type=str,
        default=defaults.precision,
        help="predict: the towers' precision: 32 (float32), bf16 (bf16 autocast) or auto (bf16 "
        "where the CPU or GPU computes it natively, else float32, said in one line)",
    )
    parser.add_argument(
        "--tower_backend",
        type=str,
        default=defaults.tower_backend,
        help="predict: the towers' engine on a CPU: torch, onnxruntime (pip install 'ssdm[export]'; float32) "
        "or auto (onnxruntime where installed); torch where onnxruntime cannot run, said in one line",
    )
    parser.add_argument(
        "--calibration",
        type=str | None,
        default=None,
        help="predict: also write depth and point clouds, from a Middlebury calib.txt, a KITTI "
        "calibration (P2, P3) or an OAK-D-style JSON",
    )
    parser.add_argument(
        "--focal",
        type=float | None,
        default=None,
        help="predict: focal length in pixels (with --baseline, instead of --calibration)",
    )
    parser.add_argument(
        "--baseline", type=float | None, default=None, help="predict: baseline in metres (with --focal)"
    )
    parser.add_argument(
        "--point_cloud",
        type=bool,
        default=True,
        help="predict: with a calibration, also write a coloured PLY of the valid pixels",
    )
    parser.add_argument(
        "--allow_untrained",
        type=bool,
        default=False,
        help="predict: run a network without trained weights (its disparities are noise)",
    )


def _check_trained(model: Any, config: Any) -> None:
    if not model.metric.trainable or model.hparams.pretrained is not None or config.get("ckpt_path"):
        return
    if config.get("allow_untrained"):
        print(f"[ssdm] predicting with an untrained {model.net_name} (--allow_untrained true)")
        return
    raise ConfigurationError(
        f"model.net {model.net_name!r} has no trained weights: give --model.pretrained NAME "
        f"({', '.join(zoo.list_pretrained())}) or --ckpt_path FILE, or --allow_untrained true to predict with "
        "random weights"
    )


def calibration_from(config: Any) -> StereoCalibration | None:
    """The calibration asked for by ``--calibration`` or ``--focal``/``--baseline``; CalibrationError otherwise."""
    path, focal, baseline = config.get("calibration"), config.get("focal"), config.get("baseline")
    if path is not None and (focal is not None or baseline is not None):
        raise CalibrationError("give --calibration FILE or --focal and --baseline, not both")
    if path is not None:
        return read_calibration(path)
    if focal is None and baseline is None:
        return None
    if focal is None or baseline is None:
        raise CalibrationError(f"--focal and --baseline go together (got focal={focal}, baseline={baseline})")
    return StereoCalibration(focal=float(focal), baseline=float(baseline))


def _check_memory_of_pairs(cli: Any, options: PredictOptions) -> None:
    """Every predict pair's memory from its headers, before any is predicted: a pair too large for the free
    memory stops the run before the first map is written (a rerun would meet that map as an existing output)."""
    datamodule, model = cli.datamodule, cli.model
    if not hasattr(datamodule, "pairs"):
        return
    datamodule.setup("predict")  # reads the file list and headers only; pairs decode lazily
    try:
        device = cli.trainer.strategy.root_device
    except Exception:  # noqa: BLE001 - a strategy without a device yet: the CPU's memory
        device = torch.device("cpu")
    margin = band_margin(model.metric, model.pipeline_config, options.dense)
    for pair in datamodule.pairs("predict"):
        height, width = pair.shape
        try:  # as fit refuses it: a pair smaller than the receptive field is all padding
            check_image_size(model.metric, pair.shape, f"pair {pair.name}")
        except ValueError as err:
            raise ConfigurationError(str(err)) from None
        with naming_pair(pair.name):
            check_memory(
                1, height, width, pair.max_disparity, model.pipeline_config, device, options.band_for(height), margin
            )


def _input_folders(datamodule: Any) -> list[str]:
    """The folders that hold the predict pairs' files (read from the file list, nothing decoded)."""
    if not hasattr(datamodule, "pairs"):
        return []
    datamodule.setup("predict")  # reads the file list and headers only; pairs decode lazily
    return sorted(
        {str(Path(file).parent) for pair in datamodule.pairs("predict") for file in getattr(pair, "files", ())}
    )


def install_predict_writer(cli: Any) -> DisparityWriter:
    """Check the predict run and add its writer to the trainer; raises ConfigurationError before any work."""
    config = cli.config_init["predict"]
    model, datamodule = cli.model, cli.datamodule
    _check_trained(model, config)
    try:
        options = PredictOptions(
            dense=bool(config.get("dense", True)),
            confidence_threshold=float(config.get("confidence_threshold", 0.85)),
            band_rows=config.get("band_rows"),
            precision=str(config.get("precision", "32")),
            tower_backend=str(config.get("tower_backend", "torch")),
        )
        output_dir = config.get("output_dir") or str(Path(cli.trainer.log_dir) / "predictions")
        writer = DisparityWriter(
            output_dir,
            format=config.get("output_format", "auto"),
            save_cost_volume=bool(config.get("save_cost_volume")),
            overwrite=bool(config.get("overwrite")),
            skip_existing=bool(config.get("skip_existing")),
            layout=config.get("output_layout") or "default",
            method=config.get("output_method") or "ssdm",
            calibration=calibration_from(config),
            point_cloud=bool(config.get("point_cloud", True)),
            # known before any work, so that an output folder inside the dataset is one line, not a traceback;
            # the input files' own folders too (a pattern may reach outside the root: --data.left '../x/*.png')
            forbidden_roots=([str(datamodule.root)] if getattr(datamodule, "root", None) is not None else [])
            + _input_folders(datamodule),
        )
        if writer.layout != "default" and hasattr(datamodule, "pairs"):
            datamodule.setup("predict")  # reads the file list only; pairs decode lazily
            writer.check_names([pair.name for pair in datamodule.pairs("predict")])
    except ValueError as err:
        raise ConfigurationError(str(err)) from None
    if writer.skip_existing and hasattr(datamodule, "pairs"):
        datamodule.setup("predict")  # reads the file list only; pairs decode lazily
        names = [pair.name for pair in datamodule.pairs("predict")]
        try:  # a name that cannot be a path under output_dir (a file named '..\\x_left.png')
            finished = writer.finished_pairs(names)
        except ValueError as err:
            raise ConfigurationError(str(err)) from None
        left = datamodule.leave_out("predict", finished)
        if finished:
            print(
                f"[ssdm] {len(finished)} of {len(names)} pairs have every output in "
                f"{Path(output_dir).resolve()} already: left out (--skip_existing)"
            )
        if not left:
            print("[ssdm] nothing left to predict")
            raise SystemExit(0)
    try:
        writer.check_outputs(datamodule, "predict")  # an existing output stops the run before it starts
    except ValueError as err:
        raise ConfigurationError(str(err)) from None
    _check_memory_of_pairs(cli, options)
    check_writable(output_dir, "output_dir")  # a read-only or full filesystem: before the first pair, not after
    # --save_cost_volume asks predict_step for the volume; otherwise what the model was built with
    model.configure_prediction(options, keep_cost_volume=True if writer.save_cost_volume else None)
    cli.trainer.callbacks.append(writer)
    # after the writer: its time counts; its line closes the run
    cli.trainer.callbacks.append(PairsPerSecond(str(Path(output_dir).resolve())))
    print(f"[ssdm] predictions go to {Path(output_dir).resolve()}")
    return writer
