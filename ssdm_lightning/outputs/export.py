"""Export a metric's descriptor tower (image -> per-pixel descriptors) for deployment: ONNX or TorchScript.

What is exported is the embedding of one whole image, ``(B, C, H, W)`` normalised gray -> ``(B, F, H, W)``
descriptors (for ``mccnn_fst``: the conv tower and the L2 normalisation), with dynamic batch, height and
width. The banded comparison that makes the cost volume (``S(d) = (<f_left(x), f_right(x - d)> + 1) / 2``
for ``mccnn_fst``) is a dot product any runtime has; :func:`similarity_from_descriptors` does it in torch for
checks. Metrics without a tower of their own (``mccnn_acrt``'s learned head compares descriptor pairs) export
their tower only.

Exporters (``FORMATS``): ``"onnx"`` (``torch.onnx.export``, opset 17; running the file needs a runtime:
``pip install 'ssdm[export]'`` brings onnx and onnxruntime) and ``"torchscript"`` (``torch.jit.trace``).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from datamodules.formats import atomic_write

__all__ = ["FORMATS", "Embedder", "export_metric", "export_path", "similarity_from_descriptors", "ExportError"]

FORMATS = ("onnx", "torchscript")
SUFFIXES = {"onnx": ".onnx", "torchscript": ".pt"}


class ExportError(ValueError):
    """An export that cannot run: an unknown format, a metric without a tower, a missing exporter."""


class Embedder(nn.Module):
    """One view's tower of a zoo metric as a plain module: ``(B, C, H, W)`` -> ``(B, F, H, W)``.

    The L2 normalisation of ``mccnn_fst`` is written with :func:`torch.nn.functional.normalize` (the zoo's
    is in place, which tracers handle less well); the values are the same.
    """

    def __init__(self, metric: nn.Module, side: str = "left") -> None:
        super().__init__()
        self.metric = metric
        self.side = side
        self.normalize = type(metric).__name__ == "MCCNNFst"

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        if self.normalize:
            return F.normalize(self.metric.tower(image, True), dim=1, eps=1e-8)
        return self.metric.embed_whole(image, self.side)


def check_format(format: str) -> str:
    if format not in FORMATS:
        raise ExportError(f"unknown export format {format!r}; valid: {', '.join(FORMATS)}")
    return format


def export_path(path: str | Path, format: str, name: str = "tower") -> Path:
    """The file an export to ``path`` writes: ``path`` with the format's suffix added when missing, or
    ``path/<name><suffix>`` when ``path`` is an existing folder."""
    path = Path(path)
    if path.is_dir():
        path = path / name
    return path if path.suffix == SUFFIXES[check_format(format)] else path.with_name(path.name + SUFFIXES[format])


def check_exportable(metric: nn.Module) -> None:
    """ExportError for a metric without a network (a hand-crafted cost)."""
    if not getattr(metric, "trainable", True):
        raise ExportError(f"{type(metric).__name__} has no network to export (it is a hand-crafted cost)")


def check_exporter(format: str) -> None:
    """ModuleNotFoundError (one line, with the install command) where ``format``'s exporter is missing."""
    if check_format(format) == "onnx" and importlib.util.find_spec("onnx") is None:
        raise ModuleNotFoundError(
            "ONNX export needs the onnx package: pip install 'ssdm[export]' (or --format torchscript, torch alone)"
        )


def export_metric(
    metric: nn.Module,
    path: str | Path,
    format: str = "onnx",
    example_shape: tuple[int, int] = (64, 96),
    side: str = "left",
    overwrite: bool = False,
) -> Path:
    """Write ``metric``'s tower to ``path`` (:func:`export_path`: the format's suffix is added when missing),
    atomically: a kill mid-export leaves no partial file, and a file that was there stays whole.

    Args:
        metric: a zoo metric with parameters (a ``StereoMetric``).
        path: output file.
        format: one of :data:`FORMATS`.
        example_shape: ``(H, W)`` of the tracing example (the exported graph takes any size).
        side: ``"left"`` or ``"right"`` (only ``siamese_unshared`` tells them apart).
        overwrite: replace an existing file; otherwise it is kept and FileExistsError raised.

    Raises:
        ExportError: an unknown format, a metric without parameters, or an example size < 1 (named in the message).
        ModuleNotFoundError: ONNX without the onnx package.
        FileExistsError: the output exists and ``overwrite`` is False.
    """
    check_exporter(format)
    check_exportable(metric)
    if min(example_shape) < 1:
        raise ExportError(f"the tracing example's height and width must be at least 1, got {tuple(example_shape)}")
    path = export_path(path, format)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    module = Embedder(metric.eval(), side).eval()
    example = torch.randn(1, int(getattr(metric, "in_channels", 1)), *example_shape)
    with torch.no_grad():
        if format == "torchscript":
            traced = torch.jit.trace(module, example)
            return atomic_write(path, lambda f: torch.jit.save(traced, f))
        return atomic_write(path, lambda f: write_onnx(module, example, f))


def write_onnx(module: nn.Module, example: torch.Tensor, f) -> None:
    """``module`` (an :class:`Embedder`) as an ONNX graph into the file object ``f``: input ``image``, output
    ``descriptors``, dynamic batch, height and width, opset 17 (what :func:`export_metric` writes and
    ``ssdm_lightning.inference.onnx_towers`` runs)."""
    # the TorchScript-based exporter: torch alone, dynamic sizes by name (the dynamo one needs onnxscript)
    torch.onnx.export(
        module, (example,), f, input_names=["image"], output_names=["descriptors"],
        dynamic_axes={"image": {0: "batch", 2: "height", 3: "width"}, "descriptors": {0: "batch", 2: "height", 3: "width"}},
        opset_version=17, dynamo=False,
    )  # fmt: skip


def similarity_from_descriptors(
    metric: nn.Module, left: torch.Tensor, right: torch.Tensor, max_disparity: int
) -> torch.Tensor:
    """The ``(B, D+1, H, W)`` similarity volume from exported descriptors ``(B, F, H, W)`` of both views,
    with the metric's own banded comparison (``-inf`` where ``x < d``): what ``metric.cost_volume`` gives."""
    return metric.volume_from_descriptors(left.contiguous(), right.contiguous(), max_disparity)


def main(argv: list[str]) -> Path:
    """``ssdm export --weights NAME_OR_CKPT --format onnx|torchscript --output FILE``.

    ``--model.pretrained NAME`` and ``--ckpt_path FILE`` are accepted for ``--weights`` (predict's spellings).
    Bad input (an unknown format or weights, a missing checkpoint, a size < 1) is one line,
    ``ssdm: error: ...``, exit 2; an output that exists (without ``--overwrite true``) or a missing exporter
    package is one line, exit 1; nothing is written in either case.
    ``--output`` may be a folder: the file is then named after the weights.
    """
    import argparse

    from ssdm_lightning.inference import load_weights
    from ssdm_lightning.outputs.writers import OutputWriteError, check_writable

    parser = argparse.ArgumentParser(prog="ssdm export", description=__doc__.split("\n\n")[0])
    parser.error = lambda message: _fail(f"ssdm export: {message}", 2)  # one line, not argparse's usage block
    parser.add_argument(
        "--weights",
        "--model.pretrained",
        "--ckpt_path",
        dest="weights",
        default="mccnn_fst_kitti",
        help="shipped weights (zoo.list_pretrained()) or an `ssdm fit` checkpoint (.ckpt)",
    )
    parser.add_argument("--format", default="onnx", help=f"one of {', '.join(FORMATS)}")
    parser.add_argument("--output", default=None, help="output file (default: <weights name>.<onnx|pt>)")
    parser.add_argument("--height", type=_positive_int, default=64, help="tracing example height (any size runs later)")
    parser.add_argument("--width", type=_positive_int, default=96, help="tracing example width")
    parser.add_argument(
        "--overwrite",
        type=_true_or_false,
        nargs="?",
        const=True,
        default=False,
        help="replace an existing output file (default: refuse)",
    )
    args = parser.parse_args(argv)
    name = Path(str(args.weights)).stem
    try:  # the arguments first (exit 2), then what the machine holds (exit 1, in export_metric)
        check_format(args.format)
        metric, net = load_weights(args.weights)
        check_exportable(metric)
    except (ValueError, FileNotFoundError) as err:
        _fail(err, 2)
    path = export_path(args.output or name, args.format, name)  # a folder gets <weights>.<suffix>
    try:
        if not path.exists() or args.overwrite:  # (an existing file is refused below, in the flag's spelling)
            check_writable(path.parent, "output folder")  # before the tracing, not after it
        export_metric(metric, path, args.format, (args.height, args.width), overwrite=args.overwrite)
    except FileExistsError:  # export_metric's own check, in the command's spelling of the flag
        _fail(f"{path} exists; pass --overwrite true to replace it", 1)
    except OSError as err:  # a full disk during the write: atomic_write left any earlier file whole
        _fail(
            err
            if isinstance(err, OutputWriteError)
            else f"{err.filename or path}: cannot be written "
            f"({err.strerror or (err.args or [err])[0]}); nothing was written",
            1,
        )
    except ModuleNotFoundError as err:
        _fail(err, 1)
    except ValueError as err:
        _fail(err, 2)
    print(f"[ssdm] exported the {net} tower of {args.weights} ({args.format}) to {path.resolve()}")
    return path


def _fail(err: BaseException, status: int) -> None:
    import sys

    print(f"ssdm: error: {err}", file=sys.stderr)
    raise SystemExit(status) from None


def _positive_int(text: str) -> int:
    import argparse

    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of at least 1, got {text!r}")
    return value


def _true_or_false(text: str) -> bool:
    import argparse

    if text.lower() in ("true", "1", "yes"):
        return True
    if text.lower() in ("false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")
