"""DisparityWriter round-trips through the datamodules' readers; refusals; ResultsTable outputs."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
import torch

from datamodules.formats import read_kitti_disparity, read_pfm
from ssdm_lightning.evaluation.report import ResultsTable
from ssdm_lightning.outputs.writers import DisparityWriter


def _prediction(names):
    g = torch.Generator().manual_seed(0)
    disp = torch.rand(len(names), 6, 9, generator=g) * 200
    disp[0, 0, 0] = float("nan")  # invalid
    disp[0, 1, 1] = 0.0  # a valid zero disparity stays valid
    return {"name": names, "disparity": disp, "cost_volume": torch.rand(len(names), 4, 6, 9, generator=g)}


def test_kitti_png_round_trip(tmp_path):
    pred = _prediction(["kitti2015/training/000000_10", "kitti2015/training/000001_10"])
    writer = DisparityWriter(str(tmp_path / "out"), save_cost_volume=True)
    written = writer.write(pred)
    assert len(written) == 6  # disparity, colour map (in its own folder), cost volume; no mask was given
    for k, name in enumerate(pred["name"]):
        paths = writer.paths_for(name, with_cost=True)
        assert paths["disparity"].suffix == ".png" and paths["color"].exists()
        disp, valid = read_kitti_disparity(paths["disparity"])
        ref = pred["disparity"][k].numpy()
        finite = np.isfinite(ref)
        np.testing.assert_array_equal(valid, finite)
        assert np.abs(disp[finite] - ref[finite]).max() <= 1 / 256 + 1e-6
        np.testing.assert_allclose(np.load(paths["cost_volume"]), pred["cost_volume"][k].numpy())


def test_pfm_round_trip(tmp_path):
    pred = _prediction(["middlebury/tsukuba"])
    writer = DisparityWriter(str(tmp_path), format="auto")
    writer.write(pred)
    path = writer.paths_for("middlebury/tsukuba")["disparity"]
    assert path.suffix == ".pfm"
    disp, valid = read_pfm(path)
    ref = pred["disparity"][0].numpy()
    np.testing.assert_array_equal(valid, np.isfinite(ref))
    np.testing.assert_array_equal(disp[valid], ref[np.isfinite(ref)])


def test_refuses_to_overwrite(tmp_path):
    pred = _prediction(["a"])
    DisparityWriter(str(tmp_path), format="pfm").write(pred)
    with pytest.raises(FileExistsError, match=r"a\.pfm exists; pass --overwrite true"):  # the command's spelling first
        DisparityWriter(str(tmp_path), format="pfm").write(pred)
    DisparityWriter(str(tmp_path), format="pfm", overwrite=True).write(pred)


def test_refuses_dataset_root(tmp_path):
    root = tmp_path / "data"
    root.mkdir()
    with pytest.raises(ValueError, match="inside the dataset folder"):
        DisparityWriter(str(root / "predictions"), forbidden_roots=[str(root)]).write(_prediction(["a"]))
    with pytest.raises(ValueError, match="inside the dataset folder"):
        DisparityWriter(str(root), forbidden_roots=[str(root)]).check_output_dir()

    class _Trainer:
        class datamodule:  # noqa: N801
            root = str(tmp_path / "data")

    writer = DisparityWriter(str(root / "x"))
    with pytest.raises(ValueError, match="inside the dataset folder"):
        writer.setup(_Trainer(), None, "predict")
    DisparityWriter(str(tmp_path / "elsewhere"), forbidden_roots=[str(root)]).check_output_dir()


def test_unknown_format_escaping_name_and_name_count_mismatch_are_refused(tmp_path):
    with pytest.raises(ValueError, match="kitti_png"):
        DisparityWriter(str(tmp_path), format="png")
    with pytest.raises(ValueError, match=r"\.\."):
        DisparityWriter(str(tmp_path)).write({"name": ["../x"], "disparity": torch.zeros(1, 2, 2)})
    with pytest.raises(ValueError, match="name"):
        DisparityWriter(str(tmp_path)).write({"name": ["a", "b"], "disparity": torch.zeros(1, 2, 2)})


def test_results_table(tmp_path):
    table = ResultsTable(title="fst / kitti2015")
    table.add("kitti2015/000000_10", wta_error=0.2, pipeline_error=0.05, epe_noc=1.5)
    table.add("kitti2015/000001_10", wta_error=0.3, pipeline_error=float("nan"), epe_noc=2.5)
    total = table.overall()
    assert total["wta_error"] == pytest.approx(0.25) and total["pipeline_error"] == pytest.approx(0.05)
    text = table.format()
    lines = text.splitlines()
    assert lines[0] == "fst / kitti2015" and "wta_error (%)" in lines[1] and "25.00" in lines[-1]
    assert len({len(line) for line in lines[1:]}) == 1  # fixed width
    csv_path = table.write_csv(tmp_path / "r.csv")
    rows = list(csv.DictReader(open(csv_path)))
    assert rows[-1]["name"] == "overall" and float(rows[0]["wta_error"]) == 0.2
    doc = json.load(open(table.write_json(tmp_path / "r.json")))
    assert doc["rows"][1]["pipeline_error"] is None and doc["overall"]["n"] == 2
    with pytest.raises(FileExistsError, match="r.csv"):
        table.write_csv(tmp_path / "r.csv")
    with pytest.raises(FileExistsError, match="r.json"):
        table.write_json(tmp_path / "r.json")
    assert math.isnan(ResultsTable().overall()["wta_error"])


def test_writer_in_trainer_predict(tmp_path):
    import lightning as L
    from torch.utils.data import DataLoader

    class _Module(L.LightningModule):
        def predict_step(self, batch, batch_idx):
            return {"name": batch["name"], "disparity": batch["left"][:, 0] * 0 + batch_idx + 1.5}

    data = [{"name": f"pair{k}", "left": torch.zeros(1, 4, 5)} for k in range(2)]
    collate = lambda items: {"name": [i["name"] for i in items], "left": torch.stack([i["left"] for i in items])}  # noqa: E731
    writer = DisparityWriter(str(tmp_path / "pred"), format="pfm")
    trainer = L.Trainer(callbacks=[writer], logger=False, enable_progress_bar=False, enable_model_summary=False)
    trainer.predict(_Module(), DataLoader(data, batch_size=1, collate_fn=collate), return_predictions=False)
    disp, valid = read_pfm(tmp_path / "pred" / "pair1.pfm")
    assert valid.all() and np.all(disp == 2.5)


@pytest.mark.parametrize(
    "argv, title", [(["--model", "ad"], "ad"), (["--model", "mccnn_fst", "--strategy", "mil"], "mccnn_fst (mil)")]
)
def test_ssdm_test_titles_its_table_and_names_the_logged_units(argv, title, tmp_path, monkeypatch, capsys):
    # a baseline no strategy trained is titled by its name alone; the logged rates are said to be fractions
    from ssdm_lightning.cli.command import main

    monkeypatch.chdir(tmp_path)
    main(
        [
            "test",
            *argv,
            "--data",
            "synthetic",
            "--data.num_pairs",
            "1",
            "--trainer.logger",
            "false",
            "--trainer.enable_progress_bar",
            "false",
        ]
    )
    out = capsys.readouterr().out.splitlines()
    assert title in out and "name           wta_error (%)" in out[out.index(title) + 1]
    assert any("the logged test/* error rates are fractions" in line for line in out)


def test_colour_map_spans_the_maps_own_valid_range_with_a_legend_below():
    import cv2

    from ssdm_lightning.outputs.writers import colorize_disparity, disparity_range

    jet = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[None], cv2.COLORMAP_JET)[0]
    disp = np.full((120, 200), 20.0, np.float32)
    disp[10, 10], disp[20, 20] = 7.0, 34.0  # an OAK-D-like range, 7-34 px of a 96 px search
    valid = np.ones_like(disp, bool)
    valid[0, :5] = False
    disp[0, :5] = 90.0  # invalid pixels do not widen the range
    assert disparity_range(disp, valid) == (7.0, 34.0)
    color = colorize_disparity(disp, valid)
    assert color.shape == (120 + 24, 200, 3)  # the legend: max(24, H // 10) rows
    assert (color[10, 10] == jet[0]).all() and (color[20, 20] == jet[255]).all()
    assert (color[0, :5] == 0).all()
    assert (color[30, 30] == jet[round((20 - 7) / 27 * 255)]).all()
    legend = color[120:129]  # the bar (2/5 of the legend): the scale from its lowest to its highest colour
    assert (legend[:, 0] == jet[0]).all() and (legend[:, -1] == jet[255]).all()
    assert color[129:].any()  # the labels
    fixed = colorize_disparity(disp, valid, (0.0, 96.0), legend=False)  # a shared scale, for side-by-side figures
    assert fixed.shape == (120, 200, 3) and (fixed[20, 20] == jet[round(34 / 96 * 255)]).all()
    assert colorize_disparity(disp, np.zeros_like(valid))[:120].max() == 0  # nothing valid: black, no error
    assert (colorize_disparity(np.full((4, 4), 5.0), np.ones((4, 4), bool), legend=False) == jet[128]).all()
