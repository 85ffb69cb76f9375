"""The metric's towers in onnxruntime, where it is installed (``pip install 'ssdm[export]'``).

``PredictOptions(tower_backend="onnxruntime")`` (``ssdm predict --tower_backend onnxruntime``) embeds both images
with the metric's tower exported to ONNX in memory (the graph ``ssdm export`` writes) and compares the descriptors
with the metric's own banded similarity (:meth:`zoo.StereoMetric.volume_in_chunks`, row chunk by row
chunk as ``cost_volume`` does), so only the towers change engine. onnxruntime rounds differently: the descriptors agree with
torch's to about 1e-6, and a few WTA pixels in a million may change (``tests/ssdm_lightning/inference/
test_onnx_towers.py``). ``"auto"`` times both engines' tower on a row chunk of the first image and takes
onnxruntime where it is installed, on a CPU, for float32 towers, and measurably faster; ``"torch"`` (the default)
never uses it.

Where onnxruntime is missing, or cannot export or run a metric's tower (a hand-crafted cost has none), the towers
run in torch, said in one line: the result is then torch's, never a third one.
"""

from __future__ import annotations

import functools
import importlib.util
import io
import time
import warnings
import weakref
from collections.abc import Callable

import torch

__all__ = ["TOWER_BACKENDS", "OnnxTowers", "onnxruntime_installed", "volume_function"]

TOWER_BACKENDS = ("torch", "onnxruntime", "auto")

# a metric -> its exported towers and the parameters' state they were exported from
_EXPORTED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
#: "auto" takes onnxruntime where its tower runs at least this many times torch's (below, the timing's noise)
AUTO_MARGIN = 1.1


def onnxruntime_installed() -> bool:
    """onnxruntime can run a tower here (its package and the exporter's ``onnx`` are importable)."""
    return importlib.util.find_spec("onnxruntime") is not None and importlib.util.find_spec("onnx") is not None


def _parameters_state(metric: torch.nn.Module) -> tuple:
    # a weight changed in place (load_state_dict, an optimizer step) bumps its version: export again
    return tuple((p.data_ptr(), p._version) for p in metric.parameters())


class OnnxTowers:
    """A metric's towers as onnxruntime sessions: :meth:`cost_volume` is ``metric.cost_volume``'s volume.

    Build it with :meth:`export` (the export runs there, not in the constructor)."""

    def __init__(self, metric: torch.nn.Module, sessions: dict[str, object]) -> None:
        self.metric = metric
        self.sessions = sessions  # side -> onnxruntime.InferenceSession
        self.measured_speedup: float | None = None  # "auto": :meth:`speedup` on the first image, once

    @classmethod
    def export(cls, metric: torch.nn.Module, threads: int | None = None) -> OnnxTowers:
        """Export ``metric``'s tower (both towers where they differ) and open an onnxruntime session for each.

        Raises:
            ModuleNotFoundError: onnxruntime or onnx is missing.
            ExportError: the metric has no tower (a hand-crafted cost).
            Exception: whatever the exporter or onnxruntime raise for a tower they cannot take.
        """
        import onnxruntime

        from ssdm_lightning.outputs.export import Embedder, check_exportable, write_onnx

        check_exportable(metric)
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = int(threads or torch.get_num_threads())
        options.log_severity_level = 3  # its warnings are not the user's business; failures still raise
        sides = ("left",) if getattr(metric, "shared_towers", True) else ("left", "right")
        sessions = {}
        for side in sides:
            module = Embedder(metric.eval(), side).eval()
            example = torch.randn(1, int(getattr(metric, "in_channels", 1)), 64, 96)
            buffer = io.BytesIO()
            # the exporter's warnings (constant folding, shape inference) are about the graph, not the user's run
            with torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                write_onnx(module, example, buffer)  # the graph `ssdm export` writes
            sessions[side] = onnxruntime.InferenceSession(
                buffer.getvalue(), options, providers=["CPUExecutionProvider"]
            )
        sessions.setdefault("right", sessions["left"])
        return cls(metric, sessions)

    def embed(self, image: torch.Tensor, side: str = "left") -> torch.Tensor:
        """Descriptors ``(B, F, H, W)`` float32 of a whole CPU image ``(B, C, H, W)``."""
        array = image.detach().float().contiguous().numpy()
        (out,) = self.sessions[side].run(["descriptors"], {"image": array})
        return torch.from_numpy(out)

    def embed_rows(self, image: torch.Tensor, side: str, r0: int, r1: int) -> torch.Tensor:
        """Rows ``r0..r1-1`` of :meth:`embed`'s descriptors, from those rows and a halo of half the receptive
        field each side: the zero padding of the exported graph reaches no kept row, as in torch's chunks."""
        half = int(getattr(self.metric, "receptive_field", 1)) // 2
        lo, hi = max(0, r0 - half), min(image.shape[2], r1 + half)
        return self.embed(image[:, :, lo:hi], side)[:, :, r0 - lo : r1 - lo]

    @torch.no_grad()
    def cost_volume(
        self, left: torch.Tensor, right: torch.Tensor, max_disparity: int, out: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``(B, D+1, H, W)``: the metric's banded similarity of onnxruntime's descriptors, row chunk by row
        chunk into one volume (the chunks of ``metric.cost_volume``, so the descriptors stay in cache; ``out``
        as there)."""
        metric = self.metric
        _, height, _ = metric._check_pair(left, right, max_disparity)
        rows = metric.row_chunk if metric.row_chunk > 0 else height
        return metric.volume_in_chunks(left, right, max_disparity, rows, self.embed_rows, out=out)

    def speedup(self, image: torch.Tensor, repeats: int = 2) -> float:
        """Torch's time over onnxruntime's for the tower on one row chunk of ``image`` (best of ``repeats``)."""
        metric = self.metric
        rows = min(image.shape[2], metric.row_chunk if metric.row_chunk > 0 else image.shape[2])
        times = {"torch": [], "onnxruntime": []}
        with torch.no_grad():
            for _ in range(repeats):
                start = time.perf_counter()
                metric._embed_rows(image, "left", 0, rows)
                times["torch"].append(time.perf_counter() - start)
                start = time.perf_counter()
                self.embed_rows(image, "left", 0, rows)
                times["onnxruntime"].append(time.perf_counter() - start)
        return min(times["torch"]) / max(min(times["onnxruntime"]), 1e-9)


@functools.cache
def _say_once(line: str) -> None:
    print(line, flush=True)


def exported_towers(metric: torch.nn.Module) -> OnnxTowers:
    """:meth:`OnnxTowers.export` of ``metric``, kept while its weights stay as they are."""
    state = _parameters_state(metric)
    cached = _EXPORTED.get(metric)
    if cached is not None and cached[0] == state:
        return cached[1]
    towers = OnnxTowers.export(metric)
    _EXPORTED[metric] = (state, towers)
    return towers


def first_line(error: BaseException) -> str:
    """The first line of ``error``'s message (onnxruntime's run a whole graph dump after it), or its class."""
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


def volume_function(
    metric: torch.nn.Module,
    backend: str,
    device: torch.device,
    bf16: bool,
    torch_volume: Callable[..., torch.Tensor],
    probe: torch.Tensor | None = None,
) -> Callable[..., torch.Tensor]:
    """``(left, right, max_disparity, out=None) -> (B, D+1, H, W)``: the onnxruntime towers' ``cost_volume`` where
    ``backend`` asks for them and they can run, else ``torch_volume`` (the metric's own, in its precision).

    ``bf16``: the towers' precision resolved to bf16, which onnxruntime does not run here. ``"auto"`` times both
    engines' tower on one row chunk of ``probe`` (the first image; once per export) and takes onnxruntime only
    where it is at least :data:`AUTO_MARGIN` times faster. Where onnxruntime fails on a pair, ``torch_volume``
    computes it and the rest. Every choice and fall-back is said once per process, in one line."""
    if backend not in TOWER_BACKENDS:
        raise ValueError(f"tower_backend must be one of {', '.join(TOWER_BACKENDS)}, got {backend!r}")
    if backend == "torch":
        return torch_volume
    asked = backend == "onnxruntime"
    if device.type != "cpu":
        if asked:
            _say_once(f"[ssdm] tower_backend onnxruntime: the pair is on {device.type}; the towers run in torch")
        return torch_volume
    if bf16:  # "auto" precision chose bf16 (a CPU that computes it natively): torch's bf16 towers are faster
        if asked:
            _say_once("[ssdm] tower_backend onnxruntime: the towers' precision is bf16; they run in torch")
        return torch_volume
    if not onnxruntime_installed():
        if asked:
            _say_once("[ssdm] onnxruntime is not installed (pip install 'ssdm[export]'); the towers run in torch")
        return torch_volume
    if not getattr(metric, "trainable", True):
        if asked:
            _say_once(f"[ssdm] {type(metric).__name__} has no tower for onnxruntime; it runs in torch")
        return torch_volume
    try:
        towers = exported_towers(metric)
    except Exception as error:  # an exporter or runtime that cannot take this tower: torch's result, said
        _say_once(
            f"[ssdm] onnxruntime cannot run the tower of {type(metric).__name__} ({first_line(error)}); it runs in torch"
        )
        return torch_volume
    if backend == "auto":
        faster = _measured_choice(towers, probe)
        if faster is None or faster < AUTO_MARGIN:
            return torch_volume
    failed = False

    def volume_of(
        left: torch.Tensor, right: torch.Tensor, max_disparity: int, out: torch.Tensor | None = None
    ) -> torch.Tensor:
        nonlocal failed
        if not failed:
            try:
                return towers.cost_volume(left, right, max_disparity, out=out)
            except Exception as error:  # onnxruntime's own failure: torch's result, never a third one
                failed = True
                _say_once(f"[ssdm] onnxruntime failed ({first_line(error)}); the towers run in torch")
        return torch_volume(left, right, max_disparity, out=out)  # (all of out written again)

    return volume_of


def _measured_choice(towers: OnnxTowers, probe: torch.Tensor | None) -> float | None:
    """onnxruntime's speed-up of the tower of ``towers`` (measured once per export, said once)."""
    if towers.measured_speedup is not None:
        return towers.measured_speedup
    if probe is None:
        return None
    try:
        faster = towers.speedup(probe)
    except Exception as error:  # a runtime failure on the probe: torch
        _say_once(f"[ssdm] onnxruntime failed ({first_line(error)}); the towers run in torch")
        faster = 0.0
    towers.measured_speedup = faster
    where = "run in onnxruntime" if faster >= AUTO_MARGIN else "stay in torch"
    _say_once(f"[ssdm] tower_backend auto: onnxruntime's tower ran {faster:.2f}x torch's here: the towers {where}")
    return faster
