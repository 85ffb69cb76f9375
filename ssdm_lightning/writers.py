"""Writes predicted disparities (and, on request, cost volumes) to disk during ``trainer.predict``.

Per pair named ``N`` (a name may hold ``/``: it becomes sub-folders of ``output_dir``):

* ``N.png`` (``kitti_png``: uint16, ``v = round(256 d)``, 0 invalid) or ``N.pfm`` (``pfm``: float32, ``inf``
  invalid), through :mod:`datamodules.formats`, so that the datamodules' readers read them back;
* ``N_color.png``: the disparity colour-mapped (``cv2.COLORMAP_JET``, scaled to ``[0, max]``, invalid black);
* ``N_cost.npy``: the ``(D+1, H, W)`` float32 volume, only with ``save_cost_volume=True``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import torch
from lightning.pytorch.callbacks import BasePredictionWriter

from datamodules.formats import write_kitti_disparity, write_pfm

__all__ = ["DisparityWriter", "FORMATS", "colorize_disparity"]

FORMATS = ("auto", "kitti_png", "pfm")


def colorize_disparity(disparity: np.ndarray, valid: np.ndarray, max_value: float | None = None) -> np.ndarray:
    """``(H, W)`` disparity -> ``(H, W, 3)`` uint8 BGR (JET), scaled to ``[0, max_value]``; invalid pixels black."""
    import cv2

    shown = np.where(valid, disparity, 0.0).astype(np.float32)
    top = float(max_value) if max_value else float(shown.max()) if valid.any() else 1.0
    scaled = np.clip(shown / max(top, 1e-6) * 255.0, 0, 255).astype(np.uint8)
    color = cv2.applyColorMap(scaled, cv2.COLORMAP_JET)
    color[~valid] = 0
    return color


class DisparityWriter(BasePredictionWriter):
    """A Lightning prediction writer for disparities.

    Args:
        output_dir: where files go (created when the first batch is written).
        format: ``"kitti_png"``, ``"pfm"``, or ``"auto"``: KITTI PNG for pairs whose name contains ``"kitti"``,
            PFM (Middlebury's format) otherwise.
        save_cost_volume: also write ``N_cost.npy`` when the prediction holds ``"cost_volume"``.
        overwrite: replace existing files; otherwise an existing output raises FileExistsError.
        forbidden_roots: folders the output must not be inside (dataset roots). The datamodule's ``root``
            attribute, when it has one, is added in :meth:`setup`.

    The predictions (what ``predict_step`` returns) are dicts: ``"name"`` (list[str], or taken from the batch),
    ``"disparity"`` ``(B, H, W)``, optional ``"valid"`` ``(B, H, W)`` bool (default: finite pixels),
    ``"cost_volume"`` ``(B, D+1, H, W)``, and ``"max_disparity"`` (int, scales the colour map).
    """

    def __init__(
        self,
        output_dir: str,
        format: str = "auto",
        save_cost_volume: bool = False,
        overwrite: bool = False,
        forbidden_roots: Sequence[str] | None = None,
    ) -> None:
        super().__init__(write_interval="batch")
        if format not in FORMATS:
            raise ValueError(f"unknown format {format!r}; valid: {', '.join(FORMATS)}")
        self.output_dir = str(output_dir)
        self.format = format
        self.save_cost_volume = save_cost_volume
        self.overwrite = overwrite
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
        if stage != "predict" or self.overwrite or not callable(pairs):
            return
        for pair in pairs("predict"):
            for path in self.paths_for(pair.name, with_cost=self.save_cost_volume).values():
                if path.exists():
                    raise FileExistsError(f"{path} exists; pass --overwrite true to replace it")

    def _format_for(self, name: str) -> str:
        if self.format != "auto":
            return self.format
        return "kitti_png" if "kitti" in name.lower() else "pfm"

    def paths_for(self, name: str, with_cost: bool = False) -> dict[str, Path]:
        """The files written for pair ``name``: keys ``"disparity"``, ``"color"`` and maybe ``"cost_volume"``."""
        rel = PurePosixPath(name.replace("\\", "/"))
        if rel.is_absolute() or ".." in rel.parts or not rel.parts:
            raise ValueError(f"pair name {name!r} must be a relative path without '..'")
        base = Path(self.output_dir).expanduser().resolve().joinpath(*rel.parts)
        ext = ".png" if self._format_for(name) == "kitti_png" else ".pfm"
        paths = {"disparity": base.with_name(base.name + ext), "color": base.with_name(base.name + "_color.png")}
        if with_cost:
            paths["cost_volume"] = base.with_name(base.name + "_cost.npy")
        return paths

    # -- writing ------------------------------------------------------------------------------------
    def write(self, prediction: dict[str, Any], names: Sequence[str] | None = None) -> list[Path]:
        """Write every pair of one prediction batch; returns the written paths. Usable without a Trainer."""
        import cv2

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
        valid = np.isfinite(disparity) if valid is None else torch.as_tensor(valid).bool().cpu().numpy() & np.isfinite(disparity)
        cost = prediction.get("cost_volume") if self.save_cost_volume else None
        max_disp = prediction.get("max_disparity")
        written: list[Path] = []
        for k, name in enumerate(names):
            paths = self.paths_for(name, with_cost=cost is not None)
            if not self.overwrite:
                for path in paths.values():
                    if path.exists():
                        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
            paths["disparity"].parent.mkdir(parents=True, exist_ok=True)
            d, v = disparity[k], valid[k]
            if paths["disparity"].suffix == ".png":
                write_kitti_disparity(paths["disparity"], np.where(v, d, 0.0), v)
            else:
                write_pfm(paths["disparity"], np.where(v, d, 0.0), v)
            top = None
            if max_disp is not None:  # an int, or one per pair
                flat = torch.as_tensor(max_disp).flatten()
                top = float(flat[k if flat.numel() > 1 else 0])
            if not cv2.imwrite(str(paths["color"]), colorize_disparity(d, v, top)):
                raise OSError(f"could not write {paths['color']}")
            if cost is not None:
                np.save(paths["cost_volume"], torch.as_tensor(cost[k]).detach().float().cpu().numpy())
            written.extend(paths.values())
        return written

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
        self.write(prediction, names)
