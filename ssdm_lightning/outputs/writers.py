"""Writes predicted disparities, their validity masks (and, on request, cost volumes) during ``trainer.predict``.

Layouts (``layout``), per pair named ``N`` (a name may hold ``/``: it becomes sub-folders of ``output_dir``):

* ``"default"``: ``N.png`` (``kitti_png``: uint16, ``v = round(256 d)``, 0 invalid) or ``N.pfm`` (``pfm``:
  float32, ``inf`` invalid), through :mod:`datamodules.formats`, so that the datamodules' readers read them
  back; ``N_mask.png`` (uint8, 255 where the pixel is valid, 0 where it was filled or guessed);
  ``color/N.png``: the disparity colour-mapped (``cv2.COLORMAP_JET``, scaled to the map's own valid range,
  invalid black) above a legend of its values in px;
  ``N_cost.npy``: the ``(D+1, H, W)`` float32 volume, only with ``save_cost_volume=True``.
* ``"kitti2012"`` / ``"kitti2015"`` (what the KITTI servers take, zipped): ``disp_0/NNNNNN_10.png`` (uint16 x256),
  ``mask_0/NNNNNN_10.png``, ``color/NNNNNN_10.png``; the last part of each pair's name must be ``NNNNNN_10``.
* ``"middlebury"`` (MiddEval3's SDK layout): ``[<split>/]<Scene>/disp0<METHOD>.pfm``, ``time<METHOD>.txt``
  (seconds of compute, one number), ``mask0<METHOD>.png``, and ``color/[<split>/]<Scene>.png``; the scene is
  the last part of the name, the split (``trainingQ``, ``testF``...) the one before where it is one.

With a ``calibration`` (:mod:`ssdm_lightning.outputs.geometry`) each pair also gets its depth (``N_depth.pfm`` in
metres, ``inf`` invalid; ``N_depth.png`` uint16 millimetres, 0 invalid) and, with ``point_cloud=True``, a
coloured binary PLY ``N.ply`` of the valid pixels (``depth/``, ``cloud/`` folders in the KITTI layouts;
``depth0METHOD.pfm`` / ``.png``, ``cloud0METHOD.ply`` beside the Middlebury files). Pixels the mask marks
invalid are left out of both.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import torch
from lightning.pytorch.callbacks import BasePredictionWriter

from datamodules.formats import atomic_write, write_image, write_kitti_disparity, write_pfm

__all__ = [
    "DisparityWriter",
    "FORMATS",
    "LAYOUTS",
    "colorize_disparity",
    "disparity_range",
    "LayoutError",
    "OutputWriteError",
    "check_writable",
]

FORMATS = ("auto", "kitti_png", "pfm")
LAYOUTS = ("default", "kitti2012", "kitti2015", "middlebury")
_KITTI_NAME = re.compile(r"^\d{6}_10$")
_MIDDEVAL3_SPLIT = re.compile(r"^(training|test)[QHF]$")


class LayoutError(ValueError):
    """Pair names that cannot fill an output layout (the message names the pair)."""


class OutputWriteError(OSError):
    """An output that cannot be written (a read-only or full filesystem); the message names the file or folder."""


def check_writable(folder: str | Path, what: str = "output folder") -> Path:
    """Make ``folder`` and write (and fsync) 64 KiB into an unnamed temp file in it, before any work: a
    read-only or full filesystem is one :class:`OutputWriteError` then, not a traceback after the first pair."""
    import os
    import tempfile

    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder) as probe:
            probe.write(bytes(1 << 16))
            probe.flush()
            os.fsync(probe.fileno())
    except OSError as err:
        raise OutputWriteError(
            f"{what} {folder} is not writable ({err.strerror or err}): a read-only or full "
            "filesystem? give another folder"
        ) from None
    return folder


def disparity_range(disparity: np.ndarray, valid: np.ndarray) -> tuple[float, float] | None:
    """The ``(lowest, highest)`` disparity over the ``valid`` pixels of ``(H, W)`` maps; None where none is."""
    if not valid.any():
        return None
    shown = disparity[valid]
    return float(shown.min()), float(shown.max())


def colorize_disparity(
    disparity: np.ndarray, valid: np.ndarray, value_range: tuple[float, float] | None = None, legend: bool = True
) -> np.ndarray:
    """``(H, W)`` disparity -> ``(H + L, W, 3)`` uint8 BGR (JET), invalid pixels black.

    The colours span ``value_range`` (default: the map's own valid range, :func:`disparity_range`), so a
    camera whose disparities fill 7-34 px of a 96 px search shows its whole scale rather than one blue. With
    ``legend`` a band of ``L = max(24, H // 10)`` rows below the map, a colour bar over the labels of its lowest,
    middle and highest value in px (labels where the map is at least 96 px wide); ``legend=False`` gives the
    ``(H, W, 3)`` map.
    """
    import cv2

    height, width = disparity.shape
    span = value_range if value_range is not None else disparity_range(disparity, valid)
    lo, hi = span if span is not None else (0.0, 1.0)
    if not hi > lo:  # one value everywhere: give it the middle of the scale
        lo, hi = lo - 0.5, hi + 0.5
    shown = np.where(valid, disparity, lo).astype(np.float32)
    scaled = np.clip((shown - lo) / (hi - lo) * 255.0, 0, 255).round().astype(np.uint8)
    color = cv2.applyColorMap(scaled, cv2.COLORMAP_JET)
    color[~valid] = 0
    if not legend:
        return color
    rows = max(24, height // 10)
    band = np.zeros((rows, width, 3), np.uint8)
    bar_rows = rows * 2 // 5
    ramp = np.linspace(0, 255, width).round().astype(np.uint8)[None].repeat(bar_rows, 0)
    band[:bar_rows] = cv2.applyColorMap(ramp, cv2.COLORMAP_JET)
    if width >= 96:
        values = (lo, (lo + hi) / 2, hi) if span is not None else None
        labels = [f"{v:.1f} px" for v in values] if values else ["no valid pixel"]
        anchors = (0.0, 0.5, 1.0) if values else (0.0,)
        font, room = cv2.FONT_HERSHEY_SIMPLEX, rows - bar_rows - 3  # the labels' rows, under the bar
        (_, unit), base = cv2.getTextSize("0", font, 1.0, 1)
        scale = room / (unit + base)
        for text, at in zip(labels, anchors):
            (tw, _), _ = cv2.getTextSize(text, font, scale, 1)
            x = int(min(max(at * width - tw * at, 0), width - tw))
            cv2.putText(band, text, (x, rows - 2 - round(base * scale)), font, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([color, band], axis=0)


class DisparityWriter(BasePredictionWriter):
    """A Lightning prediction writer for disparities.

    Args:
        output_dir: where files go (created when the first batch is written).
        format: ``"kitti_png"``, ``"pfm"``, or ``"auto"``: KITTI PNG for pairs whose name contains ``"kitti"``,
            PFM (Middlebury's format) otherwise. The KITTI and Middlebury layouts fix their own format.
        layout: one of :data:`LAYOUTS` (see the module docstring).
        method: the method name of the Middlebury layout's ``disp0<METHOD>.pfm`` / ``time<METHOD>.txt``.
        calibration: a :class:`~ssdm_lightning.outputs.geometry.StereoCalibration`: also write depth (and clouds).
        point_cloud: with a calibration, also write the PLY point cloud.
        save_cost_volume: also write ``N_cost.npy`` when the prediction holds ``"cost_volume"``.
        overwrite: replace existing files; otherwise an existing output raises FileExistsError.
        skip_existing: resume a prediction that was cut short: pairs whose every output exists are left out
            of the run (:meth:`finished_pairs`), and the others' files, written before the cut, are replaced.
        forbidden_roots: folders the output must not be inside (dataset roots). The datamodule's ``root``
            attribute, when it has one, is added in :meth:`setup`.

    The predictions (what ``predict_step`` returns) are dicts: ``"name"`` (list[str], or taken from the batch),
    ``"disparity"`` ``(B, H, W)``, optional ``"valid"`` ``(B, H, W)`` bool (the pixels the disparity file holds;
    default: finite pixels), optional ``"mask"`` ``(B, H, W)`` bool (the validity mask, written beside the
    disparity), ``"cost_volume"`` ``(B, D+1, H, W)`` and
    ``"seconds"`` (float, the Middlebury layout's time file).
    """

    def __init__(
        self,
        output_dir: str,
        format: str = "auto",
        save_cost_volume: bool = False,
        overwrite: bool = False,
        forbidden_roots: Sequence[str] | None = None,
        skip_existing: bool = False,
        layout: str = "default",
        method: str = "ssdm",
        calibration: Any = None,
        point_cloud: bool = True,
    ) -> None:
        super().__init__(write_interval="batch")
        if format not in FORMATS:
            raise ValueError(f"unknown format {format!r}; valid: {', '.join(FORMATS)}")
        if layout not in LAYOUTS:
            raise ValueError(f"unknown output layout {layout!r}; valid: {', '.join(LAYOUTS)}")
        if not re.fullmatch(r"[A-Za-z0-9_-]+", method):
            raise ValueError(f"method name {method!r} must be letters, digits, '_' or '-' (it names files)")
        self.layout = layout
        self.method = method
        self.calibration = calibration
        self.point_cloud = point_cloud
        self.output_dir = str(output_dir)
        self.format = format
        self.save_cost_volume = save_cost_volume
        if overwrite and skip_existing:
            raise ValueError(
                "overwrite and skip_existing exclude each other: replace every output, or keep the "
                "finished pairs' outputs and predict the rest"
            )
        self.overwrite = overwrite
        self.skip_existing = skip_existing
        self.forbidden_roots = [str(r) for r in (forbidden_roots or [])]
        self._checked = False

    # -- checks -------------------------------------------------------------------------------------
    def check_output_dir(self) -> Path:
        """Resolve ``output_dir``; ValueError when it lies inside a forbidden root."""
        out = Path(self.output_dir).expanduser().resolve()
        if out.exists() and not out.is_dir():
            raise FileExistsError(f"output_dir {out} is a file, not a folder; give a folder for the predictions")
        for root in self.forbidden_roots:
            root_path = Path(root).expanduser().resolve()
            if out == root_path or root_path in out.parents:
                raise ValueError(
                    f"output_dir {out} is inside the dataset folder {root_path}; write predictions elsewhere "
                    "(datasets are read-only reference data)"
                )
        self._checked = True
        return out

    def setup(self, trainer: Any, pl_module: Any, stage: str | None = None) -> None:
        root = getattr(getattr(trainer, "datamodule", None), "root", None)
        if root is not None and str(root) not in self.forbidden_roots:
            self.forbidden_roots.append(str(root))
        self.check_outputs(getattr(trainer, "datamodule", None), stage)

    def check_outputs(self, datamodule: Any, stage: str | None = "predict") -> None:
        """Before any prediction: FileExistsError for ``output_dir`` that is a file, or, without ``overwrite``,
        for the first output of the datamodule's predict pairs that exists."""
        self.check_output_dir()
        pairs = getattr(datamodule, "pairs", None)
        if stage != "predict" or self.overwrite or self.skip_existing or not callable(pairs):
            return
        for pair in pairs("predict"):
            for path in self.paths_for(pair.name, with_cost=self.save_cost_volume).values():
                if path.exists():
                    raise FileExistsError(
                        f"{path} exists; pass --overwrite true to replace it, or --skip_existing "
                        "true to predict only the pairs without all their outputs"
                    )

    def finished_pairs(self, names: Sequence[str]) -> list[str]:
        """The names whose every output exists (each file is written whole, so an existing file is complete;
        a pair cut short between its files has some but not all)."""
        return [
            name
            for name in names
            if all(path.exists() for path in self.paths_for(name, with_cost=self.save_cost_volume).values())
        ]

    def _format_for(self, name: str) -> str:
        if self.layout.startswith("kitti"):
            return "kitti_png"
        if self.layout == "middlebury":
            return "pfm"
        if self.format != "auto":
            return self.format
        return "kitti_png" if "kitti" in name.lower() else "pfm"

    @staticmethod
    def _parts(name: str) -> tuple[str, ...]:
        rel = PurePosixPath(name.replace("\\", "/"))
        if rel.is_absolute() or ".." in rel.parts or not rel.parts:
            raise ValueError(f"pair name {name!r} must be a relative path without '..'")
        return rel.parts

    def check_names(self, names: Sequence[str]) -> None:
        """Raise :class:`LayoutError` naming the first pair whose name cannot fill the layout (a KITTI layout
        for a name not ending in ``NNNNNN_10``, or two pairs mapped to one file); before any work."""
        seen: dict[Path, str] = {}
        for name in names:
            parts = self._parts(name)
            if self.layout.startswith("kitti") and not _KITTI_NAME.match(parts[-1]):
                raise LayoutError(
                    f"pair {name!r} cannot fill --output_layout {self.layout}: its name must end in NNNNNN_10 "
                    "(KITTI's disp_0/NNNNNN_10.png); use --output_layout default"
                )
            target = self.paths_for(name)["disparity"]
            if target in seen:
                raise LayoutError(
                    f"pairs {seen[target]!r} and {name!r} both map to {target} in --output_layout {self.layout}"
                )
            seen[target] = name

    def _with_depth(self, paths: dict[str, Path], depth: Path, cloud: Path) -> dict[str, Path]:
        if self.calibration is not None:
            paths["depth"] = depth.with_name(depth.name + ".pfm")
            paths["depth_png"] = depth.with_name(depth.name + ".png")
            if self.point_cloud:
                paths["cloud"] = cloud.with_name(cloud.name + ".ply")
        return paths

    def paths_for(self, name: str, with_cost: bool = False) -> dict[str, Path]:
        """The files written for pair ``name``: keys ``"disparity"``, ``"mask"``, ``"color"``, maybe
        ``"cost_volume"``, and ``"time"`` in the Middlebury layout."""
        parts = self._parts(name)
        out = Path(self.output_dir).expanduser().resolve()
        if self.layout.startswith("kitti"):
            stem = parts[-1]
            paths = {
                "disparity": out / "disp_0" / f"{stem}.png",
                "mask": out / "mask_0" / f"{stem}.png",
                "color": out / "color" / f"{stem}.png",
            }
            if with_cost:
                paths["cost_volume"] = out / "cost" / f"{stem}.npy"
            return self._with_depth(paths, out / "depth" / stem, out / "cloud" / stem)
        if self.layout == "middlebury":
            scene = parts[-2:] if len(parts) >= 2 and _MIDDEVAL3_SPLIT.match(parts[-2]) else parts[-1:]
            folder = out.joinpath(*scene)
            paths = {
                "disparity": folder / f"disp0{self.method}.pfm",
                "mask": folder / f"mask0{self.method}.png",
                "time": folder / f"time{self.method}.txt",
                "color": out.joinpath("color", *scene[:-1], f"{scene[-1]}.png"),
            }
            if with_cost:
                paths["cost_volume"] = folder / f"cost0{self.method}.npy"
            return self._with_depth(paths, folder / f"depth0{self.method}", folder / f"cloud0{self.method}")
        base = out.joinpath(*parts)
        ext = ".png" if self._format_for(name) == "kitti_png" else ".pfm"
        paths = {
            "disparity": base.with_name(base.name + ext),
            "mask": base.with_name(base.name + "_mask.png"),
            "color": out.joinpath("color", *parts[:-1], parts[-1] + ".png"),
        }
        if with_cost:
            paths["cost_volume"] = base.with_name(base.name + "_cost.npy")
        return self._with_depth(paths, base.with_name(base.name + "_depth"), base)

    # -- writing ------------------------------------------------------------------------------------
    def write(
        self, prediction: dict[str, Any], names: Sequence[str] | None = None, images: Sequence[np.ndarray] | None = None
    ) -> list[Path]:
        """Write every pair of one prediction batch; returns the written paths. Usable without a Trainer.

        ``images``: the pairs' left images (``(H, W)`` or ``(H, W, 3)``, [0, 255]) that colour the point clouds.
        Every file is written whole or not at all (a temp file beside it, renamed): a killed run leaves no
        half-written map.
        """
        if not self._checked:
            self.check_output_dir()
        if not isinstance(prediction, dict) or "disparity" not in prediction:
            raise TypeError("a prediction must be a dict with 'disparity' (B, H, W) and 'name' (list[str])")
        names = list(prediction.get("name") or names or [])
        disparity = torch.as_tensor(prediction["disparity"]).detach()
        if disparity.dim() == 2:
            disparity = disparity[None]
        if disparity.dim() != 3:
            raise ValueError(f"disparity: expected (B, H, W), got {tuple(disparity.shape)}")
        if len(names) != disparity.shape[0]:
            raise ValueError(f"{len(names)} name(s) for a batch of {disparity.shape[0]} disparities")
        disparity = disparity.float().cpu().numpy()
        valid = prediction.get("valid")
        valid = (
            np.isfinite(disparity)
            if valid is None
            else torch.as_tensor(valid).bool().cpu().numpy() & np.isfinite(disparity)
        )
        mask = prediction.get("mask")
        mask = None if mask is None else torch.as_tensor(mask).bool().cpu().numpy()
        region = getattr(self.calibration, "valid_region", None)
        if mask is not None and region is not None:  # pixels outside the rectified view are never valid
            mask = mask & self.calibration.region_mask(*mask.shape[1:])[None]
        cost = prediction.get("cost_volume") if self.save_cost_volume else None
        seconds = prediction.get("seconds")
        written: list[Path] = []
        for k, name in enumerate(names):
            try:
                written.extend(self._write_pair(k, name, disparity, valid, mask, cost, seconds, images))
            except FileExistsError:
                raise
            except OSError as err:  # a full disk mid-run: every file written before is whole (atomic_write)
                raise OutputWriteError(
                    f"{err.filename or self.output_dir}: cannot be written ({err.strerror or (err.args or [err])[0]}); the outputs "
                    "written before it are whole: free space and rerun with --skip_existing true"
                ) from None
        return written

    def _write_pair(
        self,
        k: int,
        name: str,
        disparity: np.ndarray,
        valid: np.ndarray,
        mask: np.ndarray | None,
        cost: Any,
        seconds: Any,
        images: Sequence[np.ndarray] | None,
    ) -> list[Path]:
        """Every output of pair ``k`` of a batch (see :meth:`write`); the paths written."""
        paths = self.paths_for(name, with_cost=cost is not None)
        if mask is None:
            paths.pop("mask")
        if seconds is None:
            paths.pop("time", None)
        if not (self.overwrite or self.skip_existing):
            for path in paths.values():
                if path.exists():
                    raise FileExistsError(
                        f"{path} exists; pass --overwrite true (in Python: DisparityWriter("
                        "overwrite=True)) to replace it, or --skip_existing true to keep it"
                    )
        for path in paths.values():
            path.parent.mkdir(parents=True, exist_ok=True)
        d, v = disparity[k], valid[k]
        if paths["disparity"].suffix == ".png":
            write_kitti_disparity(paths["disparity"], np.where(v, d, 0.0), v)
        else:
            write_pfm(paths["disparity"], np.where(v, d, 0.0), v)
        write_image(paths["color"], colorize_disparity(d, v))
        if mask is not None:
            write_image(paths["mask"], mask[k].astype(np.uint8) * 255)
        if "time" in paths:
            flat = torch.as_tensor(seconds, dtype=torch.float64).flatten()
            text = f"{float(flat[k if flat.numel() > 1 else 0]):.4f}\n".encode()
            atomic_write(paths["time"], lambda f: f.write(text), fsync=False)
        if self.calibration is not None:
            self._write_depth(paths, d, mask[k] if mask is not None else v, None if images is None else images[k])
        if cost is not None:
            volume = torch.as_tensor(cost[k]).detach().float().cpu().numpy()
            atomic_write(paths["cost_volume"], lambda f: np.save(f, volume), fsync=False)
        return list(paths.values())

    def _write_depth(self, paths: dict[str, Path], d: np.ndarray, valid: np.ndarray, image: np.ndarray | None) -> None:
        from ssdm_lightning.outputs.geometry import depth_from_disparity, point_cloud, write_depth_png, write_ply

        depth = depth_from_disparity(d, self.calibration, valid)
        write_pfm(paths["depth"], np.where(np.isfinite(depth), depth, 0.0), np.isfinite(depth))
        write_depth_png(paths["depth_png"], depth)
        if "cloud" in paths:
            if image is not None:
                image = np.clip(np.round(np.asarray(image, dtype=np.float32)), 0, 255).astype(np.uint8)
            write_ply(paths["cloud"], *point_cloud(d, self.calibration, image, valid))

    def _left_images(self, trainer: Any, names: Sequence[str]) -> list[np.ndarray] | None:
        """The left images of the named predict pairs, from the datamodule (gray, [0, 255]), for colours."""
        datamodule = getattr(trainer, "datamodule", None)
        if self.calibration is None or not self.point_cloud or not hasattr(datamodule, "pairs"):
            return None
        by_name = {pair.name: pair for pair in datamodule.pairs("predict")}
        if not all(name in by_name for name in names):
            return None
        return [by_name[name].left for name in names]

    def write_on_batch_end(
        self,
        trainer: Any,
        pl_module: Any,
        prediction: Any,
        batch_indices: Sequence[int] | None,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        names = batch.get("name") if isinstance(batch, dict) else None
        names = list(prediction.get("name") or names or [])
        self.write(prediction, names, self._left_images(trainer, names))
