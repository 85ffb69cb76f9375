"""MC-CNN networks (Zbontar & LeCun 2016): the fast (cosine) and the accurate (fully connected head) ones."""

from __future__ import annotations

import math
import sys
import warnings
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.checkpoint import checkpoint

from .base import StereoMetric
from .similarity import band_dot_into, band_dtype, band_similarity, check_max_disparity, pair_similarity

__all__ = [
    "l2_normalize",
    "bilateral_pool",
    "guide_weights",
    "guided_conv2d",
    "tower_memory_format",
    "ConvTower",
    "MCCNNFst",
    "MCCNNFstSkip",
    "MCCNNAcrt",
    "PRESETS",
    "ACRT_PRESETS",
    "ACRT_HEAD_INITS",
    "matching_head_init",
    "check_preset",
]

# Conv layers per preset, from the MC-CNN paper (fst: KITTI 4 conv layers -> 9x9, Middlebury 5 -> 11x11).
PRESETS = {"kitti": 4, "middlebury": 5}
# acrt: (conv layers, hidden fully connected layers of 384 units); KITTI 4 / 4, Middlebury 5 / 3.
ACRT_PRESETS = {"kitti": (4, 4), "middlebury": (5, 3)}
#: ``MCCNNAcrt(head_init=...)``: "matching" starts the head as an L1 distance, "random" is PyTorch's (MC-CNN's)
ACRT_HEAD_INITS = ("matching", "random")


def _is_finite_number(value: object) -> bool:
    """An int or float (not a bool) that is finite: a scale argument's type check."""
    return not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)


def check_preset(preset: str) -> int:
    """Conv layers of a preset; ``ValueError`` listing the valid presets otherwise."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; valid: {sorted(PRESETS)}")
    return PRESETS[preset]


def l2_normalize(feats: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """``F.normalize(feats, dim=1, eps=eps)`` ``(B, F, H, W)``, in place when no gradient is recorded."""
    if torch.is_grad_enabled() and feats.requires_grad:
        return F.normalize(feats, dim=1, eps=eps)
    # the same formula as F.normalize, so the same bits, without a second descriptor-sized tensor
    return feats.div_(torch.linalg.vector_norm(feats, dim=1, keepdim=True).clamp_min_(eps))


def bilateral_pool(
    descriptors: torch.Tensor,
    image: torch.Tensor,
    radius: int,
    gamma_color: float = 0.2,
    gamma_distance: float = 17.5,
    pad_height: bool = True,
) -> torch.Tensor:
    """Each descriptor becomes the mean of its ``(2 radius + 1)^2`` neighbours weighted by colour likeness.

    A neighbour ``q`` of ``p`` weighs ``exp(-|p - q| / gamma_distance) * exp(-|I(p) - I(q)| / gamma_color)``
    in the descriptor's own image (Yoon & Kweon's support weight, one image at a time): near a depth edge a
    pixel of the background pools mostly background, so the wider support does not carry the foreground
    across the edge as a fixed window would. The weights come from the image, not from parameters; the
    gradient reaches the descriptors.

    Args:
        descriptors: ``(B, F, h, W)``.
        image: ``(B, C, H, W)``, MC-CNN-normalised (``gamma_color`` is in those units; with several channels
            ``|I(p) - I(q)|`` is the mean absolute difference over them). With
            ``pad_height`` ``H == h``; without (training strips), ``H >= h`` and the image's centre ``h`` rows
            are the descriptors' rows.
        radius: window half-side, >= 1.
        pad_height: True: neighbours outside the image weigh 0 (output ``h`` rows). False: only rows that
            have all their neighbours are returned (``h - 2 radius`` rows); width is always treated as True.

    Returns:
        ``(B, F, h, W)`` or ``(B, F, h - 2 radius, W)``, not normalised.
    """
    height, width = descriptors.shape[2], descriptors.shape[3]
    crop = (image.shape[2] - height) // 2
    guide = image[:, :, crop : crop + height].to(descriptors.dtype)
    pad_rows = radius if pad_height else 0
    out_rows = height - 2 * (radius - pad_rows)
    # a NaN guide outside the image gives that neighbour weight 0 (nan_to_num below), whatever its colour
    guide_padded = F.pad(guide, (radius, radius, pad_rows, pad_rows), value=float("nan"))
    centre = guide_padded[:, :, radius : radius + out_rows, radius : radius + width]
    side = 2 * radius + 1
    weights = torch.stack(
        [
            torch.nan_to_num(
                torch.exp(
                    (guide_padded[:, :, dy : dy + out_rows, dx : dx + width] - centre).abs().mean(1, keepdim=True)
                    / -gamma_color
                ),
                nan=0.0,
            )
            * math.exp(-math.hypot(dy - radius, dx - radius) / gamma_distance)
            for dy in range(side)
            for dx in range(side)
        ]
    )  # (side^2, B, 1, out_rows, W)
    weights = weights / weights.sum(0)  # the centre weighs 1: the sum is never 0
    if torch.is_grad_enabled() and descriptors.requires_grad:
        return _WeightedShiftSum.apply(descriptors, weights, radius, pad_rows)
    return _weighted_shift_sum(descriptors, weights, radius, pad_rows)  # plain ops: an exporter can trace them


def _weighted_shift_sum(feats: torch.Tensor, weights: torch.Tensor, radius: int, pad_rows: int) -> torch.Tensor:
    """``out[:, :, y, x] = sum_k weights[k, :, :, y, x] * feats[:, :, y + dy_k - pad, x + dx_k - r]`` (zero outside).

    ``feats`` ``(B, F, h, W)``, ``weights`` ``(K, B, 1, h', W)`` with ``K = (2r + 1)^2`` -> ``(B, F, h', W)``.
    """
    side = 2 * radius + 1
    rows, width = weights.shape[3], weights.shape[4]
    padded = F.pad(feats, (radius, radius, pad_rows, pad_rows))
    # the descriptors' layout (channels-last at inference, NCHW while training: tower_memory_format)
    channels_last = not feats.is_contiguous() and feats.is_contiguous(memory_format=torch.channels_last)
    out = feats.new_zeros(feats.shape[0], feats.shape[1], rows, width)
    out = out.contiguous(memory_format=torch.channels_last) if channels_last else out
    for k in range(side * side):
        dy, dx = divmod(k, side)
        out.addcmul_(weights[k], padded[:, :, dy : dy + rows, dx : dx + width])
    return out


class _WeightedShiftSum(torch.autograd.Function):
    """:func:`_weighted_shift_sum` with its backward by hand rather than through autograd.

    Autograd's backward of each of the ``(2r + 1)^2`` shifted slices would build a whole zero-padded gradient
    of the descriptors; here both passes accumulate in place into one buffer. No gradient for the weights
    (they come from the image).
    """

    @staticmethod
    def forward(ctx, feats: torch.Tensor, weights: torch.Tensor, radius: int, pad_rows: int) -> torch.Tensor:
        out = _weighted_shift_sum(feats, weights, radius, pad_rows)
        ctx.save_for_backward(weights)
        ctx.radius, ctx.pad_rows, ctx.feats_shape = radius, pad_rows, feats.shape
        return out

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        (weights,) = ctx.saved_tensors
        radius, pad_rows = ctx.radius, ctx.pad_rows
        side = 2 * radius + 1
        rows, width = weights.shape[3], weights.shape[4]
        batch, channels, height, feat_width = ctx.feats_shape
        grad = torch.zeros(
            batch,
            channels,
            height + 2 * pad_rows,
            feat_width + 2 * radius,
            dtype=grad_out.dtype,
            device=grad_out.device,
        )
        for k in range(side * side):
            dy, dx = divmod(k, side)
            grad[:, :, dy : dy + rows, dx : dx + width].addcmul_(weights[k], grad_out)
        return grad[:, :, pad_rows : pad_rows + height, radius : radius + feat_width], None, None, None


def guide_weights(guide: torch.Tensor, gamma: float, kernel_size: int = 3, pad_height: bool = True) -> torch.Tensor:
    """Normalised colour-likeness weights of each tap of a ``k x k`` convolution, from a guide image.

    Tap ``q`` of the window around ``p`` weighs ``exp(-|I(p) - I(q)| / gamma)`` (with several channels the mean
    absolute difference over them), scaled so that a window's ``k^2`` weights sum to ``k^2``: in a region of
    one colour every weight is 1 and the convolution is the plain one. A tap outside the image weighs 1 (its
    input is the zero padding, as in the plain convolution).

    Args:
        guide: ``(B, C, H, W)``, MC-CNN-normalised (``gamma`` is in those units).
        pad_height: True: one weight set per pixel ``(B, k^2, H, W)``; False: only for the rows whose window
            lies inside the image ``(B, k^2, H - k + 1, W)``.

    Returns:
        ``(B, k^2, H', W)``: tap ``dy * k + dx`` (the order of ``F.unfold``'s kernel positions).
    """
    half = kernel_size // 2
    pad_rows = half if pad_height else 0
    rows = guide.shape[2] - 2 * (half - pad_rows)
    width = guide.shape[3]
    padded = F.pad(guide, (half, half, pad_rows, pad_rows), value=float("nan"))
    centre = padded[:, :, half : half + rows, half : half + width]
    taps = torch.cat(
        [
            (padded[:, :, dy : dy + rows, dx : dx + width] - centre).abs().mean(1, keepdim=True)
            for dy in range(kernel_size)
            for dx in range(kernel_size)
        ],
        dim=1,
    )
    weights = torch.nan_to_num(torch.exp(taps / -gamma), nan=1.0)  # outside the image: 1
    return weights * (kernel_size * kernel_size / weights.sum(1, keepdim=True))


def guided_conv2d(
    x: torch.Tensor,
    weights: torch.Tensor,
    conv_weight: torch.Tensor,
    bias: torch.Tensor | None,
    padding: tuple[int, int],
) -> torch.Tensor:
    """A pixel-adaptive convolution (Su et al. 2019): each tap's input times its weight at the output pixel.

    ``out[:, :, p] = bias + sum_o conv_weight[:, :, o] . x[:, :, p + o] * weights[:, o, p]`` (zero padding).

    Computed as one ``(k^2 F, C)`` matrix product per image, ``Y_o = conv_weight[:, :, o] . x``, then the sum of
    the ``k^2`` shifted ``Y_o`` times their weights: the products cost what the plain convolution's do. With
    gradients on, a hand-written backward (:class:`_GuidedConv`) does the same in reverse, without autograd's
    zero-padded gradient per tap.

    Args:
        x: ``(B, C, H, W)``.
        weights: ``(B, k^2, H', W')`` from :func:`guide_weights`, at the output's pixels.
        conv_weight: ``(F, C, k, k)``.
        padding: zero padding ``(rows, columns)``: ``H' = H + 2 rows - k + 1``, likewise ``W'``.

    Returns:
        ``(B, F, H', W')``, contiguous.
    """
    if torch.is_grad_enabled() and (x.requires_grad or conv_weight.requires_grad):
        out = _GuidedConv.apply(x, weights, conv_weight, padding)
    elif torch.jit.is_tracing():
        out = _guided_conv_traceable(x, weights, conv_weight, padding)
    else:
        out = _guided_conv(x, weights, conv_weight, padding)
    return out if bias is None else out + bias[:, None, None]


def _stacked_taps(conv_weight: torch.Tensor) -> torch.Tensor:
    """``(F, C, k, k)`` -> ``(k^2 F, C, 1, 1)``: the taps' weights as one 1x1 convolution, tap-major."""
    out_channels, channels, k, _ = conv_weight.shape
    return conv_weight.permute(2, 3, 0, 1).reshape(k * k * out_channels, channels, 1, 1)


def _tap_regions(
    k: int, padding: tuple[int, int], size: tuple[int, int], out_size: tuple[int, int]
) -> list[tuple[int, tuple[slice, slice], tuple[slice, slice]]]:
    """Per tap ``(dy, dx)``: the output slices whose input pixel ``p + o`` lies inside ``x`` and those input
    slices (zero padding contributes nothing, so the rest is skipped)."""
    regions = []
    for tap in range(k * k):
        dy, dx = divmod(tap, k)
        spans = []
        for offset, pad, length, out_length in (
            (dy, padding[0], size[0], out_size[0]),
            (dx, padding[1], size[1], out_size[1]),
        ):
            shift = offset - pad  # input index = output index + shift
            lo, hi = max(0, -shift), min(out_length, length - shift)
            spans.append((slice(lo, hi), slice(lo + shift, hi + shift)))
        regions.append((tap, (spans[0][0], spans[1][0]), (spans[0][1], spans[1][1])))
    return regions


def _guided_conv_traceable(
    x: torch.Tensor, weights: torch.Tensor, conv_weight: torch.Tensor, padding: tuple[int, int]
) -> torch.Tensor:
    """:func:`_guided_conv` through a zero-padded copy of the products, so that every slice follows the traced
    image size (the other one's bounds are Python ints, which a trace would freeze at the example's size)."""
    with warnings.catch_warnings():  # the kernel's side is the weights' and never changes: a constant is right
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        k = int(conv_weight.shape[2])
    batch, rows, width = weights.shape[0], weights.shape[2], weights.shape[3]
    products = F.conv2d(x, _stacked_taps(conv_weight))
    products = F.pad(products, (padding[1], padding[1], padding[0], padding[0]))
    products = products.view(batch, k * k, conv_weight.shape[0], products.shape[2], products.shape[3])
    out = products[:, 0, :, :rows, :width] * weights[:, :1]
    for tap in range(1, k * k):
        dy, dx = divmod(tap, k)
        out = out + products[:, tap, :, dy : dy + rows, dx : dx + width] * weights[:, tap : tap + 1]
    return out


def _guided_conv(
    x: torch.Tensor, weights: torch.Tensor, conv_weight: torch.Tensor, padding: tuple[int, int]
) -> torch.Tensor:
    k, out_channels = conv_weight.shape[2], conv_weight.shape[0]
    batch, _, rows, width = weights.shape
    products = F.conv2d(x, _stacked_taps(conv_weight)).view(batch, k * k, out_channels, x.shape[2], x.shape[3])
    regions = _tap_regions(k, padding, (x.shape[2], x.shape[3]), (rows, width))
    # with at most k // 2 padding (whole images and training strips alike) the centre tap reaches every output
    # pixel: it starts the sum, without a zero fill
    centre = k * k // 2 if all(0 <= pad <= k // 2 for pad in padding) else None
    if centre is None:
        out = products.new_zeros(batch, out_channels, rows, width)
    else:
        _, (oy, ox), (iy, ix) = regions[centre]
        out = products[:, centre, :, iy, ix] * weights[:, centre : centre + 1]
    for tap, (oy, ox), (iy, ix) in regions:
        if tap != centre:
            out[:, :, oy, ox].addcmul_(weights[:, tap : tap + 1, oy, ox], products[:, tap, :, iy, ix])
    return out


class _GuidedConv(torch.autograd.Function):
    """:func:`_guided_conv` with its backward by hand: the output's gradient times each tap's weights, shifted
    back into one buffer, then the 1x1 convolution's backward gives the input's and the weights' gradients.
    No gradient for the tap weights (they come from the image)."""

    @staticmethod
    def forward(ctx, x, weights, conv_weight, padding):
        ctx.dtypes = (x.dtype, conv_weight.dtype)
        device = x.device.type
        if torch.is_autocast_enabled(device):
            # the products in autocast's dtype, as F.conv2d would cast them; saved so, so that the backward's
            # convolution sees one dtype (its gradients go back in the inputs' own dtypes)
            dtype = torch.get_autocast_dtype(device)
            x, conv_weight = x.to(dtype), conv_weight.to(dtype)
        ctx.save_for_backward(x, weights, conv_weight)
        ctx.padding = padding
        return _guided_conv(x, weights, conv_weight, padding)

    @staticmethod
    def backward(ctx, grad_out):
        x, weights, conv_weight = ctx.saved_tensors
        out_channels, channels, k, _ = conv_weight.shape
        batch, _, height, width = x.shape
        grad_out = grad_out.to(x.dtype)
        grad_products = grad_out.new_zeros(batch, k * k, out_channels, height, width)
        for tap, (oy, ox), (iy, ix) in _tap_regions(k, ctx.padding, (height, width), tuple(weights.shape[2:])):
            torch.mul(weights[:, tap : tap + 1, oy, ox], grad_out[:, :, oy, ox], out=grad_products[:, tap, :, iy, ix])
        stacked = _stacked_taps(conv_weight)
        grad_x, grad_stacked, _ = torch.ops.aten.convolution_backward(
            grad_products.view(batch, k * k * out_channels, height, width),
            x,
            stacked,
            None,
            [1, 1],
            [0, 0],
            [1, 1],
            False,
            [0, 0],
            1,
            [ctx.needs_input_grad[0], ctx.needs_input_grad[2], False],
        )
        grad_w = None
        if grad_stacked is not None:
            grad_w = grad_stacked.view(k, k, out_channels, channels).permute(2, 3, 0, 1).to(ctx.dtypes[1])
        if grad_x is not None:
            grad_x = grad_x.to(ctx.dtypes[0])
        return grad_x, None, grad_w, None


def _stack_maps(first: torch.Tensor, second: torch.Tensor, layout: torch.memory_format) -> torch.Tensor:
    """``torch.cat([first, second], dim=1)`` in ``layout``. Without autograd, two copies into one buffer: on
    CPU a channels-last cat interleaves the maps pixel by pixel about 4x slower (21 vs 5 ms for a 64-row chunk
    of a KITTI image, 64 + 32 maps, one thread)."""
    if torch.is_grad_enabled() and (first.requires_grad or second.requires_grad):
        return torch.cat([first, second.contiguous(memory_format=layout)], dim=1)
    batch, maps, height, width = first.shape
    out = torch.empty(
        (batch, maps + second.shape[1], height, width),
        dtype=torch.result_type(first, second),
        device=first.device,
        memory_format=layout,
    )
    out[:, :maps].copy_(first)
    out[:, maps:].copy_(second)
    return out


def tower_memory_format(weight: torch.Tensor) -> torch.memory_format:
    """Layout of a tower's activations: NCHW while autograd records a float32 tower, else channels-last.

    oneDNN's convolution backward runs faster on NCHW maps and its forward faster channels-last; under
    autocast (bf16) the towers stay channels-last, the layout oneDNN's AMX kernels take (the measurements, with
    their dates and CPUs, are in docs/speed.md).
    """
    recording = torch.is_grad_enabled() and weight.requires_grad
    if recording and not torch.is_autocast_enabled(weight.device.type):
        return torch.contiguous_format
    return torch.channels_last


def in_layout(image: torch.Tensor, layout: torch.memory_format) -> torch.Tensor:
    """``image`` ``(B, C, H, W)`` in ``layout``, a gray image with the strides that say channels-last.

    A 1-channel image is contiguous in both layouts, and ``.contiguous(memory_format=channels_last)`` keeps its
    NCHW strides, so conv2d answers NCHW and every layer after it pays a copy into channels-last. Strided
    ``(H W, 1, W, 1)`` (the same memory) the first convolution answers channels-last, itself faster too: one
    64-row chunk of a KITTI image on 2 cores took 2 ms against 12 ms plus the 8 ms copy (2026-12-25, AMD EPYC
    with AVX2); the values agree to float32 rounding. Not while an exporter traces the tower (ONNX has no
    strides, and the trace would record the sizes as numbers).
    """
    x = image.contiguous(memory_format=layout)
    # (an export has imported torch.onnx; asking it otherwise would import it for nothing)
    tracing = torch.jit.is_tracing() or ("torch.onnx" in sys.modules and torch.onnx.is_in_onnx_export())
    if layout == torch.channels_last and x.shape[1] == 1 and not tracing:
        height, width = x.shape[2], x.shape[3]
        x = x.as_strided(x.shape, (height * width, 1, width, 1))
    return x


class ConvTower(nn.Module):
    """3x3 convolutions with ReLU between them (and after the last one only if ``final_relu``).

    Width is always zero-padded per layer; height only for whole images (see :mod:`zoo.base`). The layout of
    the activations follows :func:`tower_memory_format`; the values are the same in either (up to rounding).

    Args:
        in_channels: input channels.
        num_layers: conv layers (>= 1).
        features: feature maps per layer.
        kernel_size: odd kernel side.
        final_relu: ReLU after the last conv too (MC-CNN acrt); fst leaves it out so descriptors can be
            negative before normalisation.
        guide_gamma: 0 (plain convolutions), or every convolution is pixel-adaptive (:func:`guided_conv2d`),
            its taps weighted by their colour likeness to the centre in the input image, on this scale: a
            pixel's activations then come mostly from its own side of a colour edge, layer after layer.
    """

    def __init__(
        self,
        in_channels: int,
        num_layers: int,
        features: int,
        kernel_size: int = 3,
        final_relu: bool = False,
        guide_gamma: float = 0.0,
    ) -> None:
        super().__init__()
        for name, value in (("num_layers", num_layers), ("features", features), ("in_channels", in_channels)):
            # (features -5 reached torch as "Trying to create tensor with negative dimension")
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if kernel_size % 2 != 1:
            raise ValueError(f"kernel_size must be odd, got {kernel_size}")
        self.kernel_size = kernel_size
        self.final_relu = final_relu
        self.features = features
        self.guide_gamma = guide_gamma
        self.convs = nn.ModuleList(
            nn.Conv2d(in_channels if k == 0 else features, features, kernel_size) for k in range(num_layers)
        )

    @property
    def receptive_field(self) -> int:
        return len(self.convs) * (self.kernel_size - 1) + 1

    def forward(self, image: torch.Tensor, pad_height: bool = True) -> torch.Tensor:
        """``(B, C, H, W)`` -> ``(B, F, H, W)`` (or ``H - receptive_field + 1`` rows without height padding)."""
        return self.forward_tapped(image, pad_height)[0]

    def forward_tapped(
        self, image: torch.Tensor, pad_height: bool = True, tap: int = 0
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The output and the activation after conv ``tap`` (its ReLU included; None for ``tap`` 0).

        ``(B, C, H, W)`` -> ``(B, F, H', W)``, ``(B, F, H', W)``: without height padding the tapped map is
        cropped to the output's rows, so both describe the same pixels (the tap with a smaller patch).
        """
        if not 0 <= tap < len(self.convs):
            raise ValueError(f"tap must be in [0, {len(self.convs) - 1}] (a conv before the last), got {tap}")
        half = self.kernel_size // 2
        # conv2d's own zero padding is the same as F.pad with zeros, without the extra copy per layer
        padding = (half, half) if pad_height else (0, half)
        layout = tower_memory_format(self.convs[0].weight)
        x = in_layout(image, layout)
        last = len(self.convs) - 1
        tapped = None
        guide = guide_weights(image, self.guide_gamma, self.kernel_size, pad_height) if self.guide_gamma else None
        for k, conv in enumerate(self.convs):
            if guide is None:
                # a 1-channel input is ambiguous about its layout and conv2d may answer the other one: insist
                x = F.conv2d(x, conv.weight, conv.bias, padding=padding)
            else:
                # without height padding conv k's output rows are the image's rows k + 1 .. H - k - 2
                rows = guide if pad_height else guide[:, :, k : guide.shape[2] - k]
                x = guided_conv2d(x, rows.to(x.dtype), conv.weight, conv.bias, padding)
            x = x.contiguous(memory_format=layout)
            if k < last or self.final_relu:
                # in place: conv2d's backward needs its input, not its output, so autograd allows it (the
                # tapped map is never written again: the next ReLU works on the next conv's output)
                x = F.relu(x, inplace=True)
            if k + 1 == tap:
                tapped = x
        if tapped is not None and not pad_height:
            crop = (len(self.convs) - tap) * half  # rows the remaining convs take off each side
            tapped = tapped[:, :, crop : tapped.shape[2] - crop]
        return x, tapped


def keep_tower_arguments(
    metric: nn.Module, preset: str, features: int, num_layers: int | None, in_channels: int
) -> int:
    """Keep a tower metric's arguments under their names, resolved (``zoo.metric_config`` reads them back); the
    number of layers (the preset's where ``num_layers`` is None)."""
    layers = check_preset(preset) if num_layers is None else num_layers
    metric.preset, metric.features, metric.num_layers, metric.in_channels = preset, features, layers, in_channels
    return layers


class TowerMetric(StereoMetric):
    """Base of the metrics made of one conv tower shared by both views (``self.tower``).

    Args:
        preset: ``"kitti"`` (4 layers, 9x9) or ``"middlebury"`` (5 layers, 11x11).
        features: feature maps per layer (64).
        num_layers: overrides the preset's layer count.
        in_channels: 1 for gray input.
    """

    def __init__(
        self, preset: str = "kitti", features: int = 64, num_layers: int | None = None, in_channels: int = 1
    ) -> None:
        super().__init__()
        layers = keep_tower_arguments(self, preset, features, num_layers, in_channels)
        self.tower = ConvTower(in_channels, layers, features)
        self.receptive_field = self.tower.receptive_field


class HalfCosine:
    """MC-CNN fst's similarity of L2-normalised descriptors, ``(cos + 1) / 2`` in [0, 1]: for the metrics whose
    ``_embed`` normalises (mixed in before their base class)."""

    def similarity(self, ref: torch.Tensor, pos: torch.Tensor, max_disparity: int) -> torch.Tensor:
        # (cos + 1) / 2 == 0.5 * cos + 0.5 bit for bit (scaling by 0.5 is exact), fused into the product
        return band_similarity(ref, pos, max_disparity, "dot", scale=0.5, offset=0.5)

    def _similarity_into(self, ref: torch.Tensor, pos: torch.Tensor, max_disparity: int, out: torch.Tensor) -> None:
        band_dot_into(ref, pos, max_disparity, out, scale=0.5, offset=0.5)

    def pair_similarity(self, ref: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        return pair_similarity(ref, pos, "dot", scale=0.5, offset=0.5)


class MCCNNFst(HalfCosine, TowerMetric):
    """MC-CNN fst: a conv tower, L2-normalised descriptors, similarity ``(cos + 1) / 2`` in [0, 1].

    The (cos + 1) / 2 scale is the paper's code's, so that its margin 0.2 keeps its meaning. Arguments as
    :class:`TowerMetric`, and:

    Args:
        skip_layer: 0 (MC-CNN's descriptor), or a conv ``j`` before the last whose activations, seen through
            a 1x1 conv of ``skip_features`` maps, are appended to the descriptor before the normalisation.
            They see a ``2 j + 1`` patch, so the network can weigh, pixel by pixel, a small patch against the
            whole one (near a depth edge the whole patch also sees the other surface).
        skip_features: maps of that 1x1 conv.
        pool_radius: deprecated (0.2.0 removes it unless a pool decision keeps it). 0 (MC-CNN's descriptor), or the half-side of a window over which each normalised
            descriptor is averaged with colour-likeness weights in its own image (:func:`bilateral_pool`)
            and normalised again: a wider support that stops at colour edges, inside each tower, so the
            metric stays a cosine of per-image descriptors. The receptive field grows by ``2 pool_radius``.
        pool_gamma_color, pool_gamma_distance: the weights' colour and distance scales (> 0).
        guide_gamma: 0 (MC-CNN's plain convolutions), or the colour scale of pixel-adaptive convolutions
            in the tower (:class:`ConvTower`'s ``guide_gamma``): each 3x3 tap weighted by its colour
            likeness to the centre, so near a depth edge that is also a colour edge the descriptor is made
            mostly of its own surface, from the first layer on. No weights: the shipped ones run with it.
    """

    band_metric = "dot"
    similarity_kind = "cosine01"
    #: the smallest ``skip_layer`` the class takes (0: no skip)
    min_skip_layer = 0

    def __init__(
        self,
        preset: str = "kitti",
        features: int = 64,
        num_layers: int | None = None,
        in_channels: int = 1,
        skip_layer: int = 0,
        skip_features: int = 32,
        pool_radius: int = 0,
        pool_gamma_color: float = 0.2,
        pool_gamma_distance: float = 17.5,
        guide_gamma: float = 0.0,
    ) -> None:
        super().__init__(preset, features, num_layers, in_channels)
        low = self.min_skip_layer
        if isinstance(skip_layer, bool) or not isinstance(skip_layer, int) or not low <= skip_layer < self.num_layers:
            none = " (0: none)" if low == 0 else ""
            raise ValueError(f"skip_layer must be an int in [{low}, {self.num_layers - 1}]{none}, got {skip_layer!r}")
        if isinstance(skip_features, bool) or not isinstance(skip_features, int) or skip_features < 1:
            raise ValueError(f"skip_features must be an int >= 1, got {skip_features!r}")
        if isinstance(pool_radius, bool) or not isinstance(pool_radius, int) or pool_radius < 0:
            raise ValueError(f"pool_radius must be an int >= 0 (0: none), got {pool_radius!r}")
        if pool_radius:
            # never kept by a pool decision (docs/selection.md): its measured gain was mixed (docs/networks.md)
            warnings.warn(
                "pool_radius is deprecated and will be removed in ssdm 0.2.0 unless a validation-pool decision keeps "
                "it: its gain was mixed (docs/networks.md, pooled descriptors)",
                FutureWarning,
                stacklevel=2,
            )
        for name, value in (("pool_gamma_color", pool_gamma_color), ("pool_gamma_distance", pool_gamma_distance)):
            if not _is_finite_number(value) or value <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not _is_finite_number(guide_gamma) or guide_gamma < 0:
            raise ValueError(f"guide_gamma must be a finite number >= 0 (0: plain convolutions), got {guide_gamma!r}")
        self.guide_gamma = guide_gamma
        self.tower.guide_gamma = float(guide_gamma)
        self.skip_layer, self.skip_features = skip_layer, skip_features
        self.pool_radius, self.pool_gamma_color, self.pool_gamma_distance = (
            pool_radius,
            pool_gamma_color,
            pool_gamma_distance,
        )
        self.receptive_field = self.tower.receptive_field + 2 * pool_radius
        # no module at all without a skip, so MC-CNN's state dict (and the shipped weights) stay as they are
        self.skip = nn.Conv2d(features, skip_features, 1) if skip_layer else None

    def _embed(self, image: torch.Tensor, side: str, pad_height: bool) -> torch.Tensor:
        if self.skip is None:
            descriptors = l2_normalize(self.tower(image, pad_height))
        else:
            feats, tapped = self.tower.forward_tapped(image, pad_height, self.skip_layer)
            small = F.conv2d(tapped, self.skip.weight, self.skip.bias)
            layout = tower_memory_format(self.skip.weight)
            descriptors = l2_normalize(_stack_maps(feats, small, layout))
        if not self.pool_radius:
            return descriptors
        pooled = bilateral_pool(
            descriptors, image, self.pool_radius, self.pool_gamma_color, self.pool_gamma_distance, pad_height
        )
        return l2_normalize(pooled)


class MCCNNFstSkip(MCCNNFst):
    """MC-CNN fst with a small-patch skip: :class:`MCCNNFst` with ``skip_layer`` 2 by default.

    The descriptor is the tower's 64 maps and 32 maps read after the second conv (a 5x5 patch), normalised
    together, so the cosine weighs the two patches pixel by pixel. Registered under its own name so that a
    checkpoint, a config and the shipped weights say which of the two architectures they hold. Every other
    argument is :class:`MCCNNFst`'s (``zoo.registry.init_arguments`` and the CLI follow ``**kwargs`` to it).
    """

    min_skip_layer = 1

    def __init__(self, skip_layer: int = 2, **kwargs: Any) -> None:
        super().__init__(skip_layer=skip_layer, **kwargs)


@torch.no_grad()
def matching_head_init(fc: nn.ModuleList, out: nn.Linear, noise: float = 0.01) -> None:
    """Set a head ``out(relu(... relu(fc_1([a; b]))))`` to start as ``-|a - b|_1`` over the first channels.

    ``fc_1``'s units ``2c`` and ``2c + 1`` compute ``a_c - b_c`` and ``b_c - a_c`` (their ReLUs sum to
    ``|a_c - b_c|``) for ``c < min(F, U // 2)``; each hidden layer passes those units on (identity: they are
    >= 0 after a ReLU); ``out`` sums them with weight -1 and bias 0. Every weight gets Gaussian noise of std
    ``noise`` and every bias 0, so the other units start small and the units differ from one another.
    """
    feats = fc[0].in_features // 2
    units = fc[0].out_features
    channels = min(feats, units // 2)
    c = torch.arange(channels)
    for k, layer in enumerate(fc):
        layer.weight.normal_(0.0, noise)
        layer.bias.zero_()
        if k == 0:
            layer.weight[2 * c, c] += 1.0
            layer.weight[2 * c, feats + c] -= 1.0
            layer.weight[2 * c + 1, c] -= 1.0
            layer.weight[2 * c + 1, feats + c] += 1.0
        else:
            kept = torch.arange(2 * channels)
            layer.weight[kept, kept] += 1.0
    out.weight.normal_(0.0, noise)
    out.weight[0, : 2 * channels] = -1.0
    out.bias.zero_()


class MCCNNAcrt(StereoMetric):
    """MC-CNN acrt: a conv tower and a fully connected head on the two concatenated descriptors.

    ``S(a, b) = sigmoid(fc_out(relu(... relu(fc_1([a; b])))))`` in (0, 1). Following MC-CNN's code (and
    Pandora's port), the tower has a ReLU after its last conv too: the head, not a normalisation, reads the
    descriptors. ``fc_layers`` counts the hidden layers of ``fc_units``; a last linear layer maps to one
    logit (KITTI: 224-384-384-384-384-1, Middlebury: 224-384-384-384-1).

    The head runs only on the ``W * (D + 1)`` pairs of the band, in chunks of ``pairs_per_chunk`` pairs so
    memory stays bounded (``pairs_per_chunk * fc_units`` floats per activation). The first layer is split:
    ``fc_1([a; b]) = W_a a + W_b b + c``, so each descriptor is projected once and each pair costs one add.
    With gradients on, each chunk is checkpointed (recomputed in backward) so training memory is bounded too.

    **The head's start** (``head_init``). Trained without GT (MIL, CONTRASTIVE, CONTRASTIVE-DP), a strategy's
    labels are the metric's own best matches, so the metric must rank the true match first before it has
    learned anything. Cosine of two shared towers does (equal patches score 1); a randomly initialised head
    does not: its similarities spread by about 0.002, and training drives them to a constant. Measured on
    the indoor pairs with CONTRASTIVE-DP (64 maps, 128 units): the loss stayed at its no-information value,
    about 0.4, for 450 steps of 32 lines, and for 80 steps with Kaiming's init too. ``"matching"`` (the
    default) starts the head as ``sigmoid(-|a - b|_1)``: the first layer's units hold ``relu(a_i - b_i)``
    and ``relu(b_i - a_i)`` for the first ``min(F, U // 2)`` channels, the hidden layers pass them on, the
    last sums them; every weight also gets noise of std 0.01 so the units differ. From there the same loss
    went from 0.37 to 0.04-0.28 within 80 steps, and Middlebury v2's WTA error from 13.7% to 6.8% in 3 minutes. ``"random"`` is PyTorch's default (the MC-CNN code's), for the
    supervised baseline as published.

    Args:
        preset: ``"kitti"`` (4 conv, 4 FC) or ``"middlebury"`` (5 conv, 3 FC).
        features: conv feature maps (112).
        fc_units: hidden units of the head (384).
        num_layers: overrides the preset's conv layer count.
        fc_layers: overrides the preset's hidden FC layer count.
        in_channels: 1 for gray input.
        pairs_per_chunk: pairs the head evaluates at once.
        head_init: ``"matching"`` (an L1 distance to start from, see above) or ``"random"``.
    """

    band_metric = "head"  # a learned head, not one of band_similarity's metrics
    similarity_kind = "cosine01"  # the head ends in a sigmoid: [0, 1] like fst's

    def __init__(
        self,
        preset: str = "kitti",
        features: int = 112,
        fc_units: int = 384,
        num_layers: int | None = None,
        fc_layers: int | None = None,
        in_channels: int = 1,
        pairs_per_chunk: int = 32768,
        head_init: str = "matching",
    ) -> None:
        super().__init__()
        check_preset(preset)
        if head_init not in ACRT_HEAD_INITS:
            raise ValueError(f"unknown head_init {head_init!r}; valid: {', '.join(ACRT_HEAD_INITS)}")
        conv_default, fc_default = ACRT_PRESETS[preset]
        layers = conv_default if num_layers is None else num_layers
        hidden = fc_default if fc_layers is None else fc_layers
        if hidden < 1:
            raise ValueError(f"fc_layers must be >= 1, got {hidden}")
        if pairs_per_chunk < 1:
            raise ValueError(f"pairs_per_chunk must be >= 1, got {pairs_per_chunk}")
        self.in_channels = in_channels
        self.pairs_per_chunk = pairs_per_chunk
        self.preset, self.features, self.fc_units, self.num_layers, self.fc_layers = (
            preset,
            features,
            fc_units,
            layers,
            hidden,
        )
        self.tower = ConvTower(in_channels, layers, features, final_relu=True)
        self.receptive_field = self.tower.receptive_field
        self.fc = nn.ModuleList(nn.Linear(2 * features if k == 0 else fc_units, fc_units) for k in range(hidden))
        self.out = nn.Linear(fc_units, 1)
        self.head_init = head_init
        if head_init == "matching":
            matching_head_init(self.fc, self.out)

    def _embed(self, image: torch.Tensor, side: str, pad_height: bool) -> torch.Tensor:
        return self.tower(image, pad_height)

    def pair_similarity(self, ref: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        return self.head(ref.to(band_dtype(ref.dtype)), pos.to(band_dtype(pos.dtype)))

    def head(self, ref: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """Similarity of aligned descriptor pairs ``(..., F)`` x ``(..., F)`` -> ``(...)`` (plain, unsplit)."""
        x = torch.cat([ref, pos], dim=-1)
        for layer in self.fc:
            x = F.relu(layer(x))
        return torch.sigmoid(self.out(x)).squeeze(-1)

    def _head_chunk(self, ref_proj: torch.Tensor, pos_proj: torch.Tensor, d0: int, d1: int) -> torch.Tensor:
        """Head on disparities ``d0..d1-1`` of lines: projections ``(N, W, U)``, ``(N, D + W, U)`` -> ``(N, W, d1 - d0)``.

        ``pos_proj`` is padded with ``D`` zero rows on the left, so ``pos_{i-d}`` sits at row ``i + D - d``.
        """
        width = ref_proj.shape[1]
        shift = pos_proj.shape[1] - width  # = D
        shifted = torch.stack([pos_proj[:, shift - d : shift - d + width] for d in range(d0, d1)], dim=2)
        x = F.relu(ref_proj.unsqueeze(2) + shifted)  # (N, W, d1 - d0, U)
        for layer in self.fc[1:]:
            x = F.relu(layer(x))
        return torch.sigmoid(self.out(x)).squeeze(-1)

    def similarity(self, ref: torch.Tensor, pos: torch.Tensor, max_disparity: int) -> torch.Tensor:
        """Banded head similarity of descriptor lines ``(B, F, W)`` x ``(B, F, W)`` -> ``(B, W, D+1)``."""
        if ref.dim() != 3 or pos.dim() != 3:
            raise ValueError(f"expected (B, F, W) descriptors, got {tuple(ref.shape)} and {tuple(pos.shape)}")
        if ref.shape != pos.shape:
            raise ValueError(f"reference and positive shapes differ: {tuple(ref.shape)} vs {tuple(pos.shape)}")
        feats = self.fc[0].in_features // 2
        if ref.shape[1] != feats:
            raise ValueError(f"expected {feats} descriptor channels, got {ref.shape[1]}")
        lines, _, width = ref.shape
        check_max_disparity(max_disparity, width)
        w_first, b_first = self.fc[0].weight, self.fc[0].bias
        ref_proj = F.linear(ref.transpose(1, 2), w_first[:, :feats], b_first)  # (B, W, U)
        pos_proj = F.linear(pos.transpose(1, 2), w_first[:, feats:])  # (B, W, U)
        pos_proj = F.pad(pos_proj, (0, 0, max_disparity, 0))  # (B, D + W, U)
        n_disp = max_disparity + 1
        lines_per_chunk = max(1, min(lines, self.pairs_per_chunk // width))
        disp_per_chunk = max(1, min(n_disp, self.pairs_per_chunk // (lines_per_chunk * width)))
        grad = torch.is_grad_enabled() and (ref_proj.requires_grad or pos_proj.requires_grad)
        rows = []
        for l0 in range(0, lines, lines_per_chunk):
            rp, pp = ref_proj[l0 : l0 + lines_per_chunk], pos_proj[l0 : l0 + lines_per_chunk]
            cols = []
            for d0 in range(0, n_disp, disp_per_chunk):
                d1 = min(n_disp, d0 + disp_per_chunk)
                if grad:
                    cols.append(checkpoint(self._head_chunk, rp, pp, d0, d1, use_reentrant=False))
                else:
                    cols.append(self._head_chunk(rp, pp, d0, d1))
            rows.append(torch.cat(cols, dim=2))
        band = torch.cat(rows, dim=0)
        band = band.to(band_dtype(band.dtype))  # float32 also where autocast ran the head in bf16
        i = torch.arange(width, device=ref.device)[:, None]
        d = torch.arange(n_disp, device=ref.device)[None, :]
        return band.masked_fill(i < d, float("-inf"))
