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

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["FORMATS", "Embedder", "export_metric", "similarity_from_descriptors", "ExportError"]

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
        return self.metric._embed(image, self.side, True)


def check_format(format: str) -> str:
    if format not in FORMATS:
        raise ExportError(f"unknown export format {format!r}; valid: {', '.join(FORMATS)}")
    return format


def export_metric(
    metric: nn.Module, path: str | Path, format: str = "onnx", example_shape: tuple[int, int] = (64, 96), side: str = "left"
) -> Path:
    """Write ``metric``'s tower to ``path`` (the format's suffix is added when missing).

    Args:
        metric: a zoo metric with parameters (a ``StereoMetric``).
        path: output file.
        format: one of :data:`FORMATS`.
        example_shape: ``(H, W)`` of the tracing example (the exported graph takes any size).
        side: ``"left"`` or ``"right"`` (only ``siamese_unshared`` tells them apart).

    Raises:
        ExportError: an unknown format or a metric without parameters (named in the message).
    """
    check_format(format)
    if not getattr(metric, "trainable", True):
        raise ExportError(f"{type(metric).__name__} has no network to export (it is a hand-crafted cost)")
    path = Path(path)
    if path.suffix != SUFFIXES[format]:
        path = path.with_name(path.name + SUFFIXES[format])
    path.parent.mkdir(parents=True, exist_ok=True)
    module = Embedder(metric.eval(), side).eval()
    example = torch.randn(1, int(getattr(metric, "in_channels", 1)), *example_shape)
    with torch.no_grad():
        if format == "torchscript":
            torch.jit.trace(module, example).save(str(path))
            return path
        # the TorchScript-based exporter: torch alone, dynamic sizes by name (the dynamo one needs onnxscript)
        torch.onnx.export(
            module, (example,), str(path), input_names=["image"], output_names=["descriptors"],
            dynamic_axes={"image": {0: "batch", 2: "height", 3: "width"}, "descriptors": {0: "batch", 2: "height", 3: "width"}},
            opset_version=17, dynamo=False,
        )  # fmt: skip
    return path


def similarity_from_descriptors(metric: nn.Module, left: torch.Tensor, right: torch.Tensor, max_disparity: int) -> torch.Tensor:
    """The ``(B, D+1, H, W)`` similarity volume from exported descriptors ``(B, F, H, W)`` of both views,
    with the metric's own banded comparison (``-inf`` where ``x < d``): what ``metric.cost_volume`` gives."""
    return metric._rows_band(left.contiguous(), right.contiguous(), max_disparity).permute(0, 3, 1, 2)


def main(argv: list[str]) -> Path:
    """``ssdm export --weights NAME_OR_CKPT --format onnx|torchscript --output FILE``.

    ``--model.pretrained NAME`` and ``--ckpt_path FILE`` are accepted for ``--weights`` (predict's spellings).
    Bad input (an unknown format or weights, a missing checkpoint) is one line, ``ssdm: error: ...``, exit 2,
    before anything is loaded or written.
    """
    import argparse
    import sys

    from .inference import load_weights

    parser = argparse.ArgumentParser(prog="ssdm export", description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", "--model.pretrained", "--ckpt_path", dest="weights", default="mccnn_fst_kitti",
                        help="shipped weights (zoo.list_pretrained()) or an `ssdm fit` checkpoint (.ckpt)")
    parser.add_argument("--format", default="onnx", help=f"one of {', '.join(FORMATS)}")
    parser.add_argument("--output", default=None, help="output file (default: <weights name>.<onnx|pt>)")
    parser.add_argument("--height", type=int, default=64, help="tracing example height (any size runs later)")
    parser.add_argument("--width", type=int, default=96, help="tracing example width")
    args = parser.parse_args(argv)
    try:
        check_format(args.format)
        metric, net = load_weights(args.weights)
        output = args.output or Path(str(args.weights)).stem
        path = export_metric(metric, output, args.format, (args.height, args.width))
    except (ValueError, FileNotFoundError) as err:
        print(f"ssdm: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    print(f"[ssdm] exported the {net} tower of {args.weights} ({args.format}) to {path.resolve()}")
    return path
