"""Every model of the zoo: band vs dense vs brute force, strips vs whole images, gradients, bad input."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import zoo
from zoo import band_similarity, band_to_dense
from zoo.base import StereoMetric

MODELS = zoo.list_models()
TRAINABLE = [name for name in MODELS if zoo.get_model(name).trainable]
HEIGHT, WIDTH, DISP = 13, 24, 6


@pytest.fixture(params=["cpu", "cuda"])
def device(request: pytest.FixtureRequest) -> torch.device:
    if request.param == "cuda" and not torch.cuda.is_available():
        pytest.skip("CUDA not available")
    return torch.device(request.param)


def make(name: str, device: torch.device, **kwargs) -> StereoMetric:
    torch.manual_seed(0)
    model = zoo.get_model(name, **kwargs).to(device=device, dtype=torch.float64)
    # spread the random weights so that ReLUs and the sigmoid are not all saturated or all off
    with torch.no_grad():
        for p in model.parameters():
            p.mul_(2.0)
    return model


def images(device: torch.device, batch: int = 1, height: int = HEIGHT, width: int = WIDTH):
    gen = torch.Generator().manual_seed(1)
    left = torch.randn(batch, 1, height, width, generator=gen, dtype=torch.float64)
    right = torch.randn(batch, 1, height, width, generator=gen, dtype=torch.float64)
    return left.to(device), right.to(device)


def single_patch_descriptors(model: StereoMetric, strip: torch.Tensor, side: str) -> torch.Tensor:
    """Brute force: the descriptor of each pixel from its own ``rf x rf`` patch, zero-padded in width.

    ``strip``: ``(1, C, rf, W)`` -> ``(W, F)``.
    """
    half = model.receptive_field // 2
    padded = torch.nn.functional.pad(strip, (half, half))
    patches = torch.cat([padded[..., x : x + model.receptive_field] for x in range(strip.shape[-1])])
    return model.embed_lines(patches, side)[:, :, half]  # centre column of each patch's own embedding


@pytest.mark.parametrize("name", MODELS)
def test_band_dense_brute_force_agree(name: str, device: torch.device) -> None:
    model = make(name, device)
    left, right = images(device, height=model.receptive_field)
    band = model.line_similarity(left, right, DISP)  # (1, W, D+1)
    dense = band_to_dense(band)[0]
    desc_l = single_patch_descriptors(model, left, "left")
    desc_r = single_patch_descriptors(model, right, "right")
    pairs = [(i, j) for i in range(WIDTH) for j in range(WIDTH) if 0 <= i - j <= DISP]
    ii = torch.tensor([p[0] for p in pairs], device=device)
    jj = torch.tensor([p[1] for p in pairs], device=device)
    # one-pixel lines with D = 0: the metric on each pair alone
    brute = model.similarity(desc_l[ii].unsqueeze(-1), desc_r[jj].unsqueeze(-1), 0)[:, 0, 0]
    if isinstance(model, zoo.MCCNNAcrt):
        torch.testing.assert_close(brute, model.head(desc_l[ii], desc_r[jj]))
    # a single patch and the line differ only where a deeper layer's per-layer padding reaches: pixels
    # within half a patch of the width border, for towers of more than one layer
    half = model.receptive_field // 2
    exact_everywhere = isinstance(model, (zoo.AbsoluteDifference, zoo.Census))
    inner = torch.ones(len(pairs), dtype=torch.bool, device=device)
    if not exact_everywhere:
        inner = (ii >= half) & (ii < WIDTH - half) & (jj >= half) & (jj < WIDTH - half)
        assert inner.sum() > 20
    torch.testing.assert_close(dense[ii, jj][inner], brute[inner])
    outside = torch.ones(WIDTH, WIDTH, dtype=torch.bool, device=device)
    outside[ii, jj] = False
    assert torch.isneginf(dense[outside]).all()
    assert torch.isfinite(band[0][torch.arange(WIDTH)[:, None] >= torch.arange(DISP + 1)[None, :]]).all()


@pytest.mark.parametrize("name", MODELS)
def test_strips_equal_whole_image_rows(name: str, device: torch.device) -> None:
    model = make(name, device)
    left, right = images(device)
    volume = model.cost_volume(left, right, DISP)  # (1, D+1, H, W)
    assert volume.shape == (1, DISP + 1, HEIGHT, WIDTH)
    half = model.receptive_field // 2
    rows = list(range(half, HEIGHT - half))
    strips_l = torch.cat([left[:, :, r - half : r + half + 1] for r in rows])
    strips_r = torch.cat([right[:, :, r - half : r + half + 1] for r in rows])
    band = model.line_similarity(strips_l, strips_r, DISP)  # (rows, W, D+1)
    torch.testing.assert_close(band, volume[0, :, rows].permute(1, 2, 0))


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("block_height", [1, 3, 5])
def test_blocks_embed_to_the_rows_of_single_strips(name: str, block_height: int, device: torch.device) -> None:
    model = make(name, device)
    left, _ = images(device, batch=2, height=HEIGHT + 6)
    half = model.receptive_field // 2
    starts = [half + 1, half + 3]  # two blocks per image: (4, C, k + rf - 1, W)
    blocks = torch.cat([left[:, :, s - half : s + block_height + half] for s in starts])
    lines = model.embed_blocks(blocks, "left", block_height)  # (4 k, F, W), block-major
    singles = torch.cat(
        [
            model.embed_lines(left[b : b + 1, :, s + i - half : s + i + half + 1], "left")
            for s in starts
            for b in range(2)
            for i in range(block_height)
        ]
    )
    torch.testing.assert_close(lines, singles)
    # taller strips (more context than the receptive field) give their centre rows
    taller = torch.cat([left[:, :, s - half - 1 : s + block_height + half + 1] for s in starts])
    torch.testing.assert_close(model.embed_blocks(taller, "left", block_height), lines)
    with pytest.raises(ValueError, match=r"block_height must be an int in \[1, "):
        model.embed_blocks(blocks, "left", block_height + 1)


@pytest.mark.parametrize("name", MODELS)
def test_cells_from_descriptors_equal_the_band(name: str, device: torch.device) -> None:
    model = make(name, device)
    left, right = images(device, batch=3, height=model.receptive_field)
    ref, pos = model.embed_lines(left, "left"), model.embed_lines(right, "right")
    band = model.similarity(ref, pos, DISP)
    line, i, d = torch.nonzero(torch.isfinite(band), as_tuple=True)
    torch.testing.assert_close(model.cell_similarity(ref, pos, line, i, d), band[line, i, d])


@pytest.mark.parametrize("name", MODELS)
def test_row_chunked_inference_is_unchanged(name: str, device: torch.device) -> None:
    model = make(name, device)
    left, right = images(device, batch=2, height=17)
    whole = model.cost_volume(left, right, DISP)  # gradients on: no chunking
    feats = model.embed(left)
    model.row_chunk = 3
    with torch.no_grad():
        chunked = model.cost_volume(left, right, DISP)
        feats_chunked = model.embed(left)
    torch.testing.assert_close(chunked, whole.detach())
    torch.testing.assert_close(feats_chunked, feats.detach())
    if not isinstance(model, zoo.MCCNNAcrt):
        # the generic band path on the same descriptors (AD's box filter and census' dot trick included)
        lines_l = model.embed(left).permute(0, 2, 1, 3).reshape(-1, feats.shape[1], left.shape[-1])
        lines_r = model.embed(right, "right").permute(0, 2, 1, 3).reshape(-1, feats.shape[1], left.shape[-1])
        generic = band_similarity(lines_l, lines_r, DISP, metric=model.band_metric)
        if model.band_metric == "dot":  # fst, siamese: (cos + 1) / 2
            generic = (generic + 1) / 2
        generic = generic.reshape(2, 17, WIDTH, DISP + 1).permute(0, 3, 1, 2)
        torch.testing.assert_close(whole.detach(), generic.detach())


def test_acrt_chunks_and_presets(device: torch.device) -> None:
    model = make("mccnn_acrt", device)
    left, right = images(device, batch=3, height=9)
    ref, pos = model.embed_lines(left), model.embed_lines(right, "right")
    full = model.similarity(ref, pos, DISP)
    model.pairs_per_chunk = 7  # forces chunks over lines and disparities
    torch.testing.assert_close(model.similarity(ref, pos, DISP), full)
    kitti, mb = zoo.get_model("mccnn_acrt"), zoo.get_model("mccnn_acrt", preset="middlebury")
    assert (len(kitti.tower.convs), len(kitti.fc), kitti.receptive_field) == (4, 4, 9)
    assert (len(mb.tower.convs), len(mb.fc), mb.receptive_field) == (5, 3, 11)
    assert kitti.fc[0].in_features == 224 and kitti.fc[0].out_features == 384 and kitti.out.out_features == 1


@pytest.mark.parametrize("feats, units", [(8, 16), (8, 24), (8, 10)])
def test_matching_head_init_is_an_l1_distance(feats: int, units: int) -> None:
    from zoo.mccnn import matching_head_init

    torch.manual_seed(0)
    model = zoo.MCCNNAcrt(features=feats, fc_units=units, fc_layers=3, head_init="random")
    matching_head_init(model.fc, model.out, noise=0.0)
    a, b = torch.rand(6, feats), torch.rand(6, feats)
    kept = min(feats, units // 2)  # 10 units hold 5 channels' two halves
    expected = torch.sigmoid(-(a - b)[:, :kept].abs().sum(-1))
    torch.testing.assert_close(model.head(a, b), expected)
    torch.testing.assert_close(model.head(a, a), torch.full((6,), 0.5))
    with pytest.raises(ValueError, match="valid: matching, random"):
        zoo.MCCNNAcrt(head_init="xavier")


def test_untrained_acrt_finds_a_shift_with_the_matching_head_only() -> None:
    """The strategies without GT take the metric's own best matches as labels: the head must rank the true
    match first before training, as cosine does. A shift of 3 px of a random texture, untrained networks."""
    torch.manual_seed(0)
    right = torch.rand(1, 1, 9, 64)
    left = torch.roll(right, 3, dims=-1)  # left x = right x - 3: disparity 3
    shares = {}
    for init in zoo.ACRT_HEAD_INITS:
        torch.manual_seed(1)
        model = zoo.MCCNNAcrt(head_init=init)
        with torch.no_grad():
            # columns with every disparity, and away from the right border, whose zero padding the views
            # see at different offsets
            sim = model.line_similarity(left, right, 8)[0, 8:-5]
        shares[init] = (sim.argmax(-1) == 3).float().mean().item()
    assert shares["matching"] == 1.0
    assert shares["random"] < 0.5, shares  # PyTorch's default head: no prior that equal patches match


@pytest.mark.parametrize("name", MODELS)
def test_presets(name: str) -> None:
    assert zoo.get_model(name).receptive_field == 9
    assert zoo.get_model(name, preset="middlebury").receptive_field == 11
    with pytest.raises(ValueError, match="kitti"):
        zoo.get_model(name, preset="nope")


@pytest.mark.parametrize("name", TRAINABLE)
def test_gradients_reach_every_parameter(name: str, device: torch.device) -> None:
    model = make(name, device)
    left, right = images(device, batch=2, height=model.receptive_field + 2)
    if isinstance(model, zoo.MCCNNAcrt):
        model.pairs_per_chunk = 50  # several checkpointed chunks
    band = model.line_similarity(left, right, DISP)
    loss = band[torch.isfinite(band)].sum()
    if isinstance(model, zoo.SiameseUnshared):  # S(-, +) of MIL: two right lines, right tower only
        loss = loss + model.line_similarity(right, right.flip(-1), DISP, "right", "right").clamp(min=0).sum()
    loss.backward()
    for pname, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, pname


def test_siamese_sides_use_their_tower(device: torch.device) -> None:
    model = make("siamese_unshared", device)
    left, _ = images(device)
    assert not torch.allclose(model.embed(left, "left"), model.embed(left, "right"))
    fst = make("mccnn_fst", device)
    fst.tower.load_state_dict(model.tower_right.state_dict())
    torch.testing.assert_close(model.embed(left, "right"), fst.embed(left))


def test_parameter_free_baselines(device: torch.device) -> None:
    left, right = images(device)
    for name in ("ad", "census"):
        model = zoo.get_model(name)
        assert not model.trainable and len(list(model.parameters())) == 0
    # AD at d = 0 of an image with itself is 0; census bits are 0/1 and the cost counts differing bits
    ad = zoo.get_model("ad", window=3)
    assert ad.cost_volume(left, left, DISP)[:, 0].abs().max() == 0
    census = zoo.get_model("census", window=3).to(torch.float64)
    bits = census.embed(left)
    assert bits.shape[1] == 8 and set(bits.unique().tolist()) <= {0.0, 1.0}
    volume = census.cost_volume(left, right, DISP)
    bits_r = census.embed(right)
    y, x, d = 5, 10, 3
    assert volume[0, d, y, x] == -(bits[0, :, y, x] - bits_r[0, :, y, x - d]).abs().sum()


@pytest.mark.parametrize("name", MODELS)
def test_bad_shapes_disparities_and_sides_are_refused_naming_the_value(name: str) -> None:
    model = zoo.get_model(name)
    rf = model.receptive_field
    strip = torch.randn(2, 1, rf, WIDTH)
    image = torch.randn(1, 1, HEIGHT, WIDTH)
    with pytest.raises(ValueError, match=">= 0"):
        model.line_similarity(strip, strip, -1)
    with pytest.raises(ValueError, match=f"< the line width {WIDTH}"):
        model.line_similarity(strip, strip, WIDTH)
    with pytest.raises(ValueError, match=f"< the line width {WIDTH}"):
        model.cost_volume(image, image, WIDTH)
    with pytest.raises(ValueError, match="-1"):
        model.cost_volume(image, image, -1)
    with pytest.raises(ValueError, match="expected 1 channel"):
        model.line_similarity(strip.expand(2, 3, rf, WIDTH), strip.expand(2, 3, rf, WIDTH), 2)
    with pytest.raises(ValueError, match="expected 1 channel"):
        model.cost_volume(image.expand(1, 3, HEIGHT, WIDTH), image.expand(1, 3, HEIGHT, WIDTH), 2)
    with pytest.raises(ValueError, match=f"height {rf - 1} is shorter than the receptive field {rf}"):
        model.line_similarity(strip[:, :, 1:], strip[:, :, 1:], 2)
    with pytest.raises(ValueError, match="differ"):
        model.line_similarity(strip, strip[:1], 2)
    with pytest.raises(ValueError, match="differ"):
        model.cost_volume(image, image[..., :-1], 2)
    with pytest.raises(ValueError, match=r"\(B, 1, H, W\)"):
        model.embed(torch.randn(1, HEIGHT, WIDTH))
    with pytest.raises(ValueError, match="side"):
        model.embed(image, "middle")
    ref = model.embed_lines(strip)
    with pytest.raises(ValueError, match="differ"):
        model.similarity(ref, ref[..., :-1], 2)
    with pytest.raises(ValueError, match=f"< the line width {WIDTH}"):
        model.similarity(ref, ref, WIDTH)


def test_registry_lists_every_model_and_an_unknown_name_lists_them() -> None:
    assert set(zoo.list_models()) == {
        "mccnn_fst",
        "mccnn_fst_skip",
        "mccnn_acrt",
        "l2_embedding",
        "siamese_unshared",
        "ad",
        "census",
    }
    with pytest.raises(ValueError) as err:
        zoo.get_model("mccnn_bogus")
    for name in zoo.list_models():
        assert name in str(err.value)


def test_band_dot_blocks_agree_with_loop() -> None:
    gen = torch.Generator().manual_seed(3)
    ref = torch.randn(3, 5, 37, generator=gen, dtype=torch.float64)
    pos = torch.randn(3, 5, 37, generator=gen, dtype=torch.float64)
    loop = torch.full((3, 37, 11), float("-inf"), dtype=torch.float64)
    for d in range(11):
        loop[:, d:, d] = (ref[..., d:] * pos[..., : 37 - d]).sum(1)
    for block in (1, 4, 16, 64):
        torch.testing.assert_close(band_similarity(ref, pos, 10, block=block), loop)  # inference path
        grad_ref = ref.clone().requires_grad_()  # autograd path
        torch.testing.assert_close(band_similarity(grad_ref, pos, 10, block=block).detach(), loop)
        fused = band_similarity(ref, pos, 10, block=block, scale=0.5, offset=0.5)
        torch.testing.assert_close(fused, (loop + 1) / 2)
    with pytest.raises(ValueError, match="dot"):
        band_similarity(ref, pos, 10, metric="l1", offset=1.0)
    # a transposed (channels-last) view gives the same band
    torch.testing.assert_close(band_similarity(ref.transpose(1, 2).contiguous().transpose(1, 2), pos, 10), loop)


@pytest.mark.integration
def test_import_zoo_loads_no_lightning() -> None:
    code = "import sys, zoo; print(any(m.split('.')[0] in ('lightning', 'ssdm_lightning', 'pytorch_lightning') for m in sys.modules))"
    root = Path(__file__).resolve().parents[2]  # python -c puts the working directory on sys.path
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("name", MODELS)
def test_similarity_kind_says_the_units_of_the_similarity(name: str) -> None:
    # "cosine01": a similarity in [0, 1], MC-CNN's (cos + 1) / 2 (the pipeline's cost is -cos); "negate": minus
    # a distance or a count, <= 0 (the cost is the distance)
    model = zoo.get_model(name).double()
    strip = torch.randn(
        2, 1, model.receptive_field, WIDTH, generator=torch.Generator().manual_seed(5), dtype=torch.float64
    )
    band = model.line_similarity(strip, strip.flip(0), 4)
    finite = band[torch.isfinite(band)]
    if model.similarity_kind == "cosine01":
        assert name in ("mccnn_fst", "mccnn_fst_skip", "mccnn_acrt", "siamese_unshared")
        assert finite.min() >= 0 and finite.max() <= 1
    else:
        assert model.similarity_kind == "negate" and finite.max() <= 0


def test_tower_layout_follows_autograd_and_keeps_the_values(device: torch.device) -> None:
    """NCHW while a float32 tower is trained (faster backward), channels-last otherwise: same descriptors."""
    tower = zoo.mccnn.ConvTower(1, 3, 8).to(device)
    image = torch.randn(2, 1, 11, 17, device=device)
    trained = tower(image, pad_height=False)
    assert trained.requires_grad and trained.is_contiguous()
    with torch.no_grad():
        inferred = tower(image, pad_height=False)
    assert inferred.is_contiguous(memory_format=torch.channels_last) and not inferred.is_contiguous()
    torch.testing.assert_close(trained.detach(), inferred, rtol=1e-5, atol=1e-6)
    assert zoo.mccnn.tower_memory_format(tower.convs[0].weight.detach()) == torch.channels_last
    with torch.autocast(device.type, dtype=torch.bfloat16):
        assert zoo.mccnn.tower_memory_format(tower.convs[0].weight) == torch.channels_last


def test_gray_image_enters_the_tower_channels_last_so_no_layer_copies(device: torch.device) -> None:
    """A 1-channel image is given the strides that say channels-last: the first convolution answers in that
    layout (no copy after it) with the values of the NCHW convolution; a colour image keeps its own layout."""
    gray = torch.randn(2, 1, 9, 13, device=device)
    x = zoo.mccnn.in_layout(gray, torch.channels_last)
    assert x.stride() == (9 * 13, 1, 13, 1) and torch.equal(x, gray)
    weight, bias = torch.randn(4, 1, 3, 3, device=device), torch.randn(4, device=device)
    out = torch.nn.functional.conv2d(x, weight, bias, padding=1)
    assert out.is_contiguous(memory_format=torch.channels_last) and not out.is_contiguous()
    torch.testing.assert_close(out, torch.nn.functional.conv2d(gray, weight, bias, padding=1), rtol=1e-5, atol=1e-5)
    assert zoo.mccnn.in_layout(gray, torch.contiguous_format).is_contiguous()
    colour = torch.randn(2, 3, 9, 13, device=device)
    assert zoo.mccnn.in_layout(colour, torch.channels_last).is_contiguous(memory_format=torch.channels_last)


def test_skip_descriptor_appends_the_small_patch_and_keeps_strips_and_whole_images_equal(device: torch.device) -> None:
    torch.manual_seed(0)
    model = zoo.MCCNNFst(preset="kitti", features=8, skip_layer=2, skip_features=3).to(device, torch.float64)
    left, right = images(device, height=HEIGHT + 4)
    feats = model.embed(left)
    assert feats.shape == (1, 8 + 3, HEIGHT + 4, WIDTH)
    # by hand: the whole tower, and the first two convs (with their ReLUs) through the 1x1 conv, normalised
    x, convs = left, model.tower.convs
    for k, conv in enumerate(convs):
        x = torch.nn.functional.conv2d(x, conv.weight, conv.bias, padding=1)
        x = x if k == len(convs) - 1 else x.relu()
        if k == 1:
            small = torch.nn.functional.conv2d(x, model.skip.weight, model.skip.bias)
    expected = torch.nn.functional.normalize(torch.cat([x, small], dim=1), dim=1)
    torch.testing.assert_close(feats, expected)
    # a strip gives the rows of the whole image, so training sees the descriptor inference uses
    half = model.receptive_field // 2
    torch.testing.assert_close(model.embed_lines(left[:, :, 6 - half : 6 + half + 1]), feats[:, :, 6])
    band = model.line_similarity(left[:, :, :9], right[:, :, :9], DISP)
    band[torch.isfinite(band)].sum().backward()
    for pname, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, pname


def test_skip_descriptor_is_off_by_default_and_its_bad_values_are_refused() -> None:
    plain = zoo.MCCNNFst(preset="middlebury")
    assert plain.skip is None and all(not k.startswith("skip") for k in plain.state_dict())
    assert zoo.metric_spec(plain) == "mccnn_fst"
    skipped = zoo.MCCNNFst(preset="middlebury", skip_layer=2)
    assert zoo.metric_config(skipped)["init_args"]["skip_layer"] == 2
    rebuilt = zoo.build_metric(zoo.metric_spec(skipped))
    assert rebuilt.skip_layer == 2 and rebuilt.state_dict().keys() == skipped.state_dict().keys()
    for bad in (5, -1, 1.0, True):
        with pytest.raises(ValueError, match=r"skip_layer must be an int in \[0, 4\]"):
            zoo.MCCNNFst(preset="middlebury", skip_layer=bad)
    with pytest.raises(ValueError, match="skip_features must be an int >= 1"):
        zoo.MCCNNFst(skip_layer=1, skip_features=0)


def bilateral_pool_loop(feats: torch.Tensor, image: torch.Tensor, radius: int, gc: float, gd: float) -> torch.Tensor:
    """Pixel by pixel: the weighted mean of the in-image neighbours (the reference for ``bilateral_pool``)."""
    _, channels, height, width = feats.shape
    out = torch.zeros_like(feats)
    for y in range(height):
        for x in range(width):
            total, weights = torch.zeros(channels, dtype=feats.dtype), 0.0
            for qy in range(max(0, y - radius), min(height, y + radius + 1)):
                for qx in range(max(0, x - radius), min(width, x + radius + 1)):
                    w = math.exp(-math.hypot(qy - y, qx - x) / gd) * math.exp(
                        -float((image[0, :, qy, qx] - image[0, :, y, x]).abs().mean()) / gc
                    )
                    total += w * feats[0, :, qy, qx]
                    weights += w
            out[0, :, y, x] = total / weights
    return out


@pytest.mark.parametrize("radius, channels", [(1, 1), (2, 1), (1, 3)])
def test_bilateral_pool_matches_a_pixel_loop_and_strips_give_the_whole_images_rows(radius: int, channels: int) -> None:
    gen = torch.Generator().manual_seed(3)
    feats = torch.randn(1, 4, 9, 11, generator=gen, dtype=torch.float64)
    image = torch.randn(1, channels, 9, 11, generator=gen, dtype=torch.float64)  # colour: the mean |difference|
    whole = zoo.bilateral_pool(feats, image, radius, 0.3, 5.0)
    torch.testing.assert_close(whole, bilateral_pool_loop(feats, image, radius, 0.3, 5.0))
    # a strip: descriptors of rows 2..6 from an image strip of rows 1..7 -> the rows with every neighbour
    strip = zoo.bilateral_pool(feats[:, :, 2:7], image[:, :, 1:8], radius, 0.3, 5.0, pad_height=False)
    torch.testing.assert_close(strip, whole[:, :, 2 + radius : 7 - radius])


def test_bilateral_pool_keeps_a_background_descriptor_off_the_foreground() -> None:
    # two surfaces of different gray: each pools only its own descriptors; a 5x5 box mixes them at the edge
    image = torch.zeros(1, 1, 8, 12, dtype=torch.float64)
    image[..., 6:] = 2.0
    feats = torch.zeros(1, 2, 8, 12, dtype=torch.float64)
    feats[:, 0, :, :6], feats[:, 1, :, 6:] = 1.0, 1.0
    pooled = zoo.bilateral_pool(feats, image, 2, 0.2, 17.5)
    assert pooled[0, 1, :, :6].max() < 1e-4 and pooled[0, 0, :, 6:].max() < 1e-4
    box = torch.nn.functional.avg_pool2d(feats, 5, 1, 2, count_include_pad=False)
    assert box[0, 1, :, 5].min() > 0.3


def _keeps_strips_chunks_and_gradients(model, left, right, feats, rows: int) -> None:
    """Whole images embedded in chunks with their halo give the rows ``feats`` holds, a strip gives its row of
    the whole image, and the banded similarity of ``rows`` rows trains every parameter."""
    model.row_chunk = 5
    with torch.no_grad():
        torch.testing.assert_close(model.embed(left), feats)
    half = model.receptive_field // 2
    torch.testing.assert_close(model.embed_lines(left[:, :, 10 - half : 10 + half + 1]).detach(), feats[:, :, 10])
    band = model.line_similarity(left[:, :, :rows], right[:, :, :rows], DISP)
    band[torch.isfinite(band)].sum().backward()
    for pname, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, pname


def test_pooled_descriptor_widens_the_receptive_field_and_keeps_strips_chunks_and_gradients(
    device: torch.device,
) -> None:
    torch.manual_seed(0)
    model = zoo.MCCNNFst(preset="kitti", features=8, pool_radius=2).to(device, torch.float64)
    assert model.receptive_field == 9 + 4 and not any("pool" in k for k in model.state_dict())
    left, right = images(device, height=HEIGHT + 8)
    with torch.no_grad():
        feats = model.embed(left)
        plain = zoo.MCCNNFst(preset="kitti", features=8).to(device, torch.float64)
        plain.load_state_dict(model.state_dict())
        expected = torch.nn.functional.normalize(zoo.bilateral_pool(plain.embed(left), left, 2), dim=1)
        torch.testing.assert_close(feats, expected)
    _keeps_strips_chunks_and_gradients(model, left, right, feats, rows=13)


def test_pool_settings_round_trip_and_their_bad_values_are_refused() -> None:
    pooled = zoo.MCCNNFstSkip(preset="middlebury", pool_radius=3, pool_gamma_color=0.1)
    rebuilt = zoo.build_metric(zoo.metric_spec(pooled))
    assert (type(rebuilt), rebuilt.pool_radius, rebuilt.pool_gamma_color, rebuilt.receptive_field) == (
        zoo.MCCNNFstSkip,
        3,
        0.1,
        17,
    )
    assert zoo.metric_spec(zoo.MCCNNFst(preset="middlebury", pool_radius=0)) == "mccnn_fst"
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="pool_radius must be an int >= 0"):
            zoo.MCCNNFst(pool_radius=bad)
    for bad in (0, -0.2, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="pool_gamma_color must be a finite number > 0"):
            zoo.MCCNNFst(pool_radius=1, pool_gamma_color=bad)
    with pytest.raises(ValueError, match="pool_gamma_distance must be a finite number > 0"):
        zoo.MCCNNFst(pool_radius=1, pool_gamma_distance=0)


def guided_conv_loop(
    x: torch.Tensor, guide: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, gamma: float, pad_rows: int
) -> torch.Tensor:
    """Pixel by pixel: each 3x3 tap's input times exp(-|dI| / gamma), the window's weights scaled to sum to 9
    (a tap outside the image weighs 1 and its input is 0): the reference for ``guided_conv2d``."""
    _, _, height, width = x.shape
    rows = height + 2 * pad_rows - 2
    out = torch.zeros(1, weight.shape[0], rows, width, dtype=x.dtype)
    for y in range(rows):
        for col in range(width):
            cy = y + 1 - pad_rows  # the window's centre row in the input
            taps, values = [], []
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    qy, qx = cy + dy, col + dx
                    inside = 0 <= qy < height and 0 <= qx < width
                    diff = float((guide[0, :, qy, qx] - guide[0, :, cy, col]).abs().mean()) if inside else None
                    taps.append(1.0 if diff is None else math.exp(-diff / gamma))
                    values.append(x[0, :, qy, qx] if inside else torch.zeros(x.shape[1], dtype=x.dtype))
            scale = 9.0 / sum(taps)
            for t, (w, v) in enumerate(zip(taps, values)):
                out[0, :, y, col] += weight[:, :, t // 3, t % 3] @ v * (w * scale)
            out[0, :, y, col] += bias
    return out


@pytest.mark.parametrize("channels, pad_height", [(1, True), (3, True), (1, False)])
def test_guided_conv_matches_a_pixel_loop_and_its_backward_is_the_gradient(channels: int, pad_height: bool) -> None:
    gen = torch.Generator().manual_seed(4)
    x = torch.randn(1, 2, 6, 7, generator=gen, dtype=torch.float64, requires_grad=True)
    guide = torch.randn(1, channels, 6, 7, generator=gen, dtype=torch.float64)
    weight = torch.randn(3, 2, 3, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(3, generator=gen, dtype=torch.float64, requires_grad=True)
    taps = zoo.guide_weights(guide, 0.7, pad_height=pad_height)
    padding = (1, 1) if pad_height else (0, 1)
    out = zoo.guided_conv2d(x, taps, weight, bias, padding)
    torch.testing.assert_close(
        out, guided_conv_loop(x.detach(), guide, weight.detach(), bias.detach(), 0.7, padding[0])
    )
    with torch.no_grad():  # the plain ops (what an exporter traces) give the same values
        torch.testing.assert_close(zoo.guided_conv2d(x, taps, weight, bias, padding), out)
    assert torch.autograd.gradcheck(lambda x, w, b: zoo.guided_conv2d(x, taps, w, b, padding), (x, weight, bias))


def test_guided_tower_is_the_plain_one_on_one_colour_and_keeps_strips_chunks_and_gradients(
    device: torch.device,
) -> None:
    torch.manual_seed(0)
    model = zoo.MCCNNFstSkip(preset="kitti", features=8, guide_gamma=0.5).to(device, torch.float64)
    plain = zoo.MCCNNFstSkip(preset="kitti", features=8).to(device, torch.float64)
    plain.load_state_dict(model.state_dict())  # no weights of its own
    assert model.receptive_field == plain.receptive_field == 9
    flat = torch.ones(1, 1, 12, 20, dtype=torch.float64, device=device)
    with torch.no_grad():
        torch.testing.assert_close(model.embed(flat), plain.embed(flat))  # every tap weighs 1
    left, right = images(device, height=HEIGHT + 8)
    with torch.no_grad():
        feats = model.embed(left)
        assert (feats - plain.embed(left)).abs().max() > 1e-3
    _keeps_strips_chunks_and_gradients(model, left, right, feats, rows=9)


def test_guided_tower_keeps_a_descriptor_on_its_own_side_of_a_colour_edge() -> None:
    # the content beyond a strong colour edge moves the descriptors next to it far less than in the plain tower
    torch.manual_seed(1)
    model = zoo.MCCNNFst(preset="kitti", features=8, guide_gamma=0.2).double().eval()
    plain = zoo.MCCNNFst(preset="kitti", features=8).double().eval()
    plain.load_state_dict(model.state_dict())
    image = torch.randn(1, 1, 10, 16, dtype=torch.float64) * 0.05
    image[..., 8:] += 3.0
    other = image.clone()
    other[..., 8:] += torch.randn(1, 1, 10, 8, dtype=torch.float64) * 0.05  # other texture, same colour beyond x 8
    with torch.no_grad():
        moved = {
            name: (net.embed(other) - net.embed(image))[..., 5:8].abs().max().item()
            for name, net in (("guided", model), ("plain", plain))
        }
    assert moved["guided"] < 0.02 * moved["plain"], moved


def test_guide_gamma_round_trips_and_its_bad_values_are_refused() -> None:
    guided = zoo.MCCNNFstSkip(preset="middlebury", guide_gamma=0.5)
    rebuilt = zoo.build_metric(zoo.metric_spec(guided))
    assert (type(rebuilt), rebuilt.guide_gamma, rebuilt.tower.guide_gamma) == (zoo.MCCNNFstSkip, 0.5, 0.5)
    assert zoo.metric_spec(zoo.MCCNNFst(preset="middlebury", guide_gamma=0)) == "mccnn_fst"
    for bad in (-0.1, float("nan"), float("inf"), True, "0.5"):
        with pytest.raises(ValueError, match="guide_gamma must be a finite number >= 0"):
            zoo.MCCNNFst(guide_gamma=bad)


def test_guided_tower_trains_under_bf16_autocast() -> None:
    # the hand-written backward sees one dtype (autocast's) and hands back float32 gradients near float32's
    torch.manual_seed(0)
    net = zoo.MCCNNFstSkip(preset="kitti", features=8, guide_gamma=0.5)
    strips = torch.randn(2, 1, 12, 30)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        net.embed(strips, pad_height=False).float().sum().backward()
    mixed = [p.grad.clone() for p in net.parameters()]
    assert all(g.dtype == torch.float32 for g in mixed)
    net.zero_grad()
    net.embed(strips, pad_height=False).sum().backward()
    for g, p in zip(mixed, net.parameters()):
        assert (g - p.grad).abs().max() <= 0.1 * p.grad.abs().max()


def test_pool_radius_is_deprecated_where_it_is_used_and_silent_where_off() -> None:
    import warnings

    with pytest.warns(FutureWarning, match="pool_radius is deprecated and will be removed in ssdm 0.2.0"):
        zoo.MCCNNFst(preset="kitti", pool_radius=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a saved config's pool_radius 0 loads without a word
        zoo.MCCNNFst(preset="kitti", pool_radius=0)


@pytest.mark.parametrize("row_chunk", [4, 0])
@pytest.mark.parametrize("name", ["mccnn_fst_skip", "ad", "census"])
def test_cost_volume_into_a_given_buffer_is_the_same_volume(name: str, row_chunk: int, device: torch.device) -> None:
    """``out`` receives the volume (chunked or not, AD's own path too) and is what comes back, permuted; a
    buffer of another shape, dtype or layout is refused by name."""
    torch.manual_seed(0)
    model = zoo.get_model(name, preset="kitti").to(device, torch.float64).eval()
    model.row_chunk = row_chunk  # 4: several chunks of the 13 rows; 0: the whole image at once
    left, right = images(device, batch=2)
    with torch.no_grad():
        expected = model.cost_volume(left, right, DISP)
        buffer = torch.full((2, HEIGHT, WIDTH, DISP + 1), 7.0, dtype=torch.float64, device=device)
        got = model.cost_volume(left, right, DISP, out=buffer)
    assert got.data_ptr() == buffer.data_ptr() and got.shape == expected.shape
    torch.testing.assert_close(got, expected, rtol=0, atol=0)
    with torch.no_grad():
        for bad, says in (
            (torch.empty(2, HEIGHT, WIDTH, DISP, dtype=torch.float64, device=device), "shape"),
            (torch.empty(2, HEIGHT, WIDTH, DISP + 1, device=device), "dtype"),
            (torch.empty(2, HEIGHT, DISP + 1, WIDTH, dtype=torch.float64, device=device).transpose(2, 3), "contiguous"),
        ):
            with pytest.raises(ValueError, match=f"out must be a contiguous .*{says}"):
                model.cost_volume(left, right, DISP, out=bad)
