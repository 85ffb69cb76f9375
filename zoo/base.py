"""The interface every metric of the zoo implements.

A metric embeds image strips (training) or whole images (inference) into per-pixel descriptors and turns a
pair of descriptor lines into a banded similarity ``(B, W, D+1)`` (see :mod:`zoo.similarity`). Higher is
more similar for every metric, hand-crafted costs included (they return minus the cost).

Padding convention, so that training and inference see the same metric: every convolution pads the width
by its half size with zeros, in training and at test time; at test time it also pads the height, so the
output keeps the size of the input. A strip of ``receptive_field`` rows centred on row ``r`` therefore
embeds to exactly row ``r`` of the full-image embedding, for every row at least ``receptive_field // 2``
away from the top and bottom borders.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from .similarity import BAND_METRICS, band_similarity, check_max_disparity, pair_similarity

__all__ = ["StereoMetric"]

SIDES = ("left", "right")


def check_volume_out(out: torch.Tensor | None, left: torch.Tensor, max_disparity: int) -> None:
    """That ``out`` (None, or the buffer a :meth:`StereoMetric.cost_volume` writes into) is a contiguous
    ``(B, H, W, D+1)`` tensor of ``left``'s ``(B, C, H, W)`` dtype and device; a ``ValueError`` saying what is
    wrong."""
    if out is None:
        return
    batch, _, height, width = left.shape
    shape = (batch, height, width, max_disparity + 1)
    if not isinstance(out, torch.Tensor):
        raise ValueError(f"out must be a {shape} tensor or None, got {type(out).__name__}")
    wrong = []
    if tuple(out.shape) != shape:
        wrong.append(f"shape {tuple(out.shape)}")
    if out.dtype != left.dtype:
        wrong.append(f"dtype {out.dtype}")
    if out.device != left.device:
        wrong.append(f"device {out.device}")
    if not out.is_contiguous():
        wrong.append("not contiguous")
    if wrong:
        raise ValueError(
            f"out must be a contiguous {shape} tensor (B, H, W, D+1) of {left.dtype} on {left.device}, "
            f"got {', '.join(wrong)}"
        )


class StereoMetric(nn.Module):
    """Base class: subclasses set ``in_channels``, ``receptive_field`` and implement ``_embed``.

    Attributes:
        in_channels: channels of the input images (1 for gray).
        receptive_field: the side of the square patch one descriptor sees (odd).
        band_metric: how descriptors compare: ``"dot"``, ``"l1"`` or ``"l2"`` (see ``band_similarity``), or
            ``"head"`` for a learned head that overrides ``similarity`` (``mccnn_acrt``).
        trainable: False for the parameter-free baselines.
        similarity_kind: the units of the similarity, which say how it becomes a matching cost: ``"cosine01"``
            for MC-CNN's ``(cos + 1) / 2`` in [0, 1] (the cost is ``-cos``), ``"negate"`` for minus a distance
            or a count (the cost is the distance).
    """

    in_channels: int = 1
    receptive_field: int = 1
    band_metric: str = "dot"
    trainable: bool = True
    similarity_kind: str = "negate"
    #: both views go through the same tower (False: ``siamese_unshared``, whose ``side`` picks one of two)
    shared_towers: bool = True
    #: rows embedded and compared at a time when gradients are off (0: whole images). Valid because every
    #: metric of the zoo is row-local: a row's descriptor depends only on rows within receptive_field // 2.
    row_chunk: int = 64

    def _embed(self, image: torch.Tensor, side: str, pad_height: bool) -> torch.Tensor:
        raise NotImplementedError

    # -- input checks -------------------------------------------------------------------------------
    def _check_pair(self, left: torch.Tensor, right: torch.Tensor, max_disparity: int) -> tuple[int, int, int]:
        """``(B, H, W)`` of a pair of ``(B, C, H, W)`` images of the same shape, ``max_disparity`` checked
        against their width (``ValueError`` naming what is wrong)."""
        self._check_image(left, "left", 1)
        self._check_image(right, "right", 1)
        if left.shape != right.shape:
            raise ValueError(f"left and right images differ: {tuple(left.shape)} vs {tuple(right.shape)}")
        batch, _, height, width = left.shape
        check_max_disparity(max_disparity, width)
        return batch, height, width

    def _check_image(self, image: torch.Tensor, name: str, min_height: int) -> None:
        if not isinstance(image, torch.Tensor) or image.dim() != 4:
            shape = tuple(image.shape) if isinstance(image, torch.Tensor) else type(image).__name__
            raise ValueError(f"{name}: expected a (B, {self.in_channels}, H, W) tensor, got {shape}")
        if image.shape[1] != self.in_channels:
            raise ValueError(
                f"{name}: expected {self.in_channels} channel(s), got {image.shape[1]} (shape {tuple(image.shape)})"
            )
        if image.shape[2] < min_height:
            raise ValueError(
                f"{name}: height {image.shape[2]} is shorter than the receptive field {self.receptive_field} "
                f"of {type(self).__name__}"
            )

    # -- public API ---------------------------------------------------------------------------------
    def embed(self, image: torch.Tensor, side: str = "left", pad_height: bool = True) -> torch.Tensor:
        """Per-pixel descriptors.

        Args:
            image: ``(B, C, H, W)``.
            side: ``"left"`` or ``"right"``: which tower (only ``siamese_unshared`` tells them apart).
            pad_height: True for whole images (output ``(B, F, H, W)``); False for training strips (output
                ``(B, F, H - receptive_field + 1, W)``).
        """
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        self._check_image(image, "image", 1 if pad_height else self.receptive_field)
        height = image.shape[2]
        rows = self._rows_per_chunk(height)
        if not pad_height or rows >= height:
            return self._embed(image, side, pad_height)
        # no autograd here (chunks only then): each chunk is copied into one buffer in its own layout, where
        # a cat of channels-last chunks runs several times slower on CPU
        out = None
        for r0 in range(0, height, rows):
            part = self._embed_rows(image, side, r0, min(height, r0 + rows))
            if out is None:
                layout = (
                    torch.channels_last
                    if part.is_contiguous(memory_format=torch.channels_last) and not part.is_contiguous()
                    else torch.contiguous_format
                )
                out = torch.empty(
                    (part.shape[0], part.shape[1], height, part.shape[3]),
                    dtype=part.dtype,
                    device=part.device,
                    memory_format=layout,
                )
            out[:, :, r0 : r0 + part.shape[2]].copy_(part)
        return out

    def embed_whole(self, image: torch.Tensor, side: str = "left") -> torch.Tensor:
        """Descriptors ``(B, F, H, W)`` of a whole image ``(B, C, H, W)`` in one pass, without :meth:`embed`'s
        checks and row chunks: the tower as a tracer or exporter sees it (``ssdm_lightning.outputs.export``)."""
        return self._embed(image, side, True)

    def volume_from_descriptors(self, left: torch.Tensor, right: torch.Tensor, max_disparity: int) -> torch.Tensor:
        """The similarity volume ``(B, D+1, H, W)`` of both views' descriptors ``(B, F, H, W)`` (from
        :meth:`embed` or an exported tower), ``-inf`` where ``x < d``: what :meth:`cost_volume` gives.
        Without gradients the rows go in chunks straight into one volume, as in :meth:`cost_volume`."""
        height = left.shape[2]
        rows = self._rows_per_chunk(height)
        if rows >= height:
            return self._rows_band(left, right, max_disparity).permute(0, 3, 1, 2)
        # the descriptors are given: a chunk's rows are theirs
        return self.volume_in_chunks(left, right, max_disparity, rows, lambda maps, side, r0, r1: maps[:, :, r0:r1])

    def _rows_per_chunk(self, height: int) -> int:
        """Row chunk for whole images: chunks keep activations in cache; with gradients on, no chunking
        (the halo rows would be recomputed and the graph kept anyway)."""
        if self.row_chunk <= 0 or torch.is_grad_enabled():
            return height
        return self.row_chunk

    def _embed_rows(self, image: torch.Tensor, side: str, r0: int, r1: int) -> torch.Tensor:
        """Rows ``r0..r1-1`` of the whole-image embedding ``(B, F, r1 - r0, W)``.

        Embeds the rows with a halo of ``receptive_field // 2`` rows each side. Where the image has the whole
        halo, the rows are embedded as a training strip (no height padding: each layer computes only the rows
        the next one needs, about 8% fewer FLOPs than padding a 64-row chunk of an 11x11 tower), which gives
        exactly those rows (see the module docstring). At the top and bottom the halo is cut by the border:
        there the chunk is padded, whose zero padding reaches at most ``receptive_field // 2`` rows in, so the
        kept rows equal the full embedding's too.
        """
        half = self.receptive_field // 2
        if r0 - half >= 0 and r1 + half <= image.shape[2]:
            return self._embed(image[:, :, r0 - half : r1 + half], side, False)
        lo, hi = max(0, r0 - half), min(image.shape[2], r1 + half)
        return self._embed(image[:, :, lo:hi], side, True)[:, :, r0 - lo : r1 - lo]

    def similarity(self, ref: torch.Tensor, pos: torch.Tensor, max_disparity: int) -> torch.Tensor:
        """Banded similarity of descriptor lines ``(B, F, W)`` x ``(B, F, W)`` -> ``(B, W, D+1)``."""
        return band_similarity(ref, pos, max_disparity, metric=self.band_metric)

    def pair_similarity(self, ref: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        """Similarity of aligned descriptor pairs ``(N, F)`` x ``(N, F)`` -> ``(N,)``: one band cell each.

        The default asks :meth:`similarity` for lines one pixel wide (exact for every metric, and slow for
        the dot product's tiled kernel); metrics that compare descriptors by a formula override it.
        """
        if type(self).similarity is StereoMetric.similarity and self.band_metric in BAND_METRICS:
            return pair_similarity(ref, pos, self.band_metric)
        return self.similarity(ref.unsqueeze(-1), pos.unsqueeze(-1), 0)[:, 0, 0]

    def cell_similarity(
        self, ref: torch.Tensor, pos: torch.Tensor, line: torch.Tensor, i: torch.Tensor, d: torch.Tensor
    ) -> torch.Tensor:
        """Band cells ``similarity(ref, pos, D)[line, i, d]`` computed from the descriptors alone, in float32.

        What a training loss needs: a hinge reads a few cells per line, so their gradient reaches the
        descriptors without the ``(B, W, D+1)`` band ever entering the autograd graph.

        Args:
            ref, pos: ``(B, F, W)`` descriptor lines.
            line, i, d: ``(N,)`` int64: cells with ``0 <= i - d`` (the caller keeps to the band's finite cells).

        Returns:
            ``(N,)``.
        """
        ref_cols = ref.transpose(1, 2)[line, i]  # (N, F): rows of the channels-last (B, W, F) layout
        pos_cols = pos.transpose(1, 2)[line, i - d]
        with torch.autocast(ref.device.type, enabled=False):
            return self.pair_similarity(ref_cols, pos_cols)

    def line_similarity(
        self,
        ref_strip: torch.Tensor,
        pos_strip: torch.Tensor,
        max_disparity: int,
        ref_side: str = "left",
        pos_side: str = "right",
    ) -> torch.Tensor:
        """Banded similarity of the centre rows of two strips of ``receptive_field`` rows.

        Args:
            ref_strip, pos_strip: ``(B, C, receptive_field, W)``.

        Returns:
            ``(B, W, D+1)``.
        """
        if ref_strip.shape != pos_strip.shape:
            raise ValueError(
                f"reference and positive strips differ: {tuple(ref_strip.shape)} vs {tuple(pos_strip.shape)}"
            )
        check_max_disparity(max_disparity, ref_strip.shape[-1])
        ref = self.embed_lines(ref_strip, ref_side)
        pos = self.embed_lines(pos_strip, pos_side)
        return self.similarity(ref, pos, max_disparity)

    def embed_lines(self, strip: torch.Tensor, side: str = "left") -> torch.Tensor:
        """Descriptors of the centre row of strips: ``(B, C, h, W)`` -> ``(B, F, W)``.

        ``h`` must be at least the receptive field; the centre row of the output is returned.
        """
        return self.embed_blocks(strip, side, 1)

    def embed_blocks(self, strips: torch.Tensor, side: str = "left", block_height: int = 1) -> torch.Tensor:
        """Descriptors of every line of blocks of consecutive rows, each block embedded once.

        Args:
            strips: ``(G, C, k + h - 1, W)``: ``G`` blocks of ``k = block_height`` lines with ``h // 2`` rows of
                context above and below (``h >= receptive_field``, odd).
            block_height: k.

        Returns:
            ``(G * k, F, W)``, block-major: line ``g * k + i`` is row ``i`` of block ``g``. With ``k = 1`` this
            is :meth:`embed_lines`; row ``i`` equals the whole-image embedding's row (see the module docstring).
        """
        rows = (
            strips.shape[2] - self.receptive_field + 1 if isinstance(strips, torch.Tensor) and strips.dim() == 4 else 0
        )
        if isinstance(block_height, bool) or not isinstance(block_height, int) or not 1 <= block_height <= max(rows, 1):
            raise ValueError(
                f"block_height must be an int in [1, {max(rows, 1)}] for strips of shape "
                f"{tuple(strips.shape) if isinstance(strips, torch.Tensor) else type(strips).__name__}, got {block_height!r}"
            )
        feats = self.embed(strips, side, pad_height=False)  # (G, F, k + h - rf, W)
        if feats.shape[2] == 1:
            # squeeze's backward is a view, so the gradient keeps the layout the convolutions ran in
            # (select's backward would build a fresh NCHW tensor)
            return feats.squeeze(2)
        first = (feats.shape[2] - block_height) // 2  # strips taller than k + rf - 1: the centre k rows
        feats = feats[:, :, first : first + block_height]
        blocks, channels, _, width = feats.shape
        # (G, F, k, W) -> (G, k, F, W) -> (G k, F, W): a view of channels-last maps, a copy of NCHW ones
        return feats.permute(0, 2, 1, 3).reshape(blocks * block_height, channels, width)

    def cost_volume(
        self, left: torch.Tensor, right: torch.Tensor, max_disparity: int, out: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Similarity volume of whole images, each image embedded once.

        Args:
            left, right: ``(B, C, H, W)``.
            max_disparity: D, ``0 <= D < W``.
            out: None, or a contiguous ``(B, H, W, D+1)`` tensor of ``left``'s dtype and device that receives
                the volume (no autograd): a stream of frames of one size then writes every frame's volume
                into the same memory instead of fresh pages, whose first touch costs.

        Returns:
            ``(B, D+1, H, W)`` with ``[b, d, y, x] = S(left(y, x), right(y, x - d))``, ``-inf`` where ``x < d``
            (with ``out``: ``out.permute(0, 3, 1, 2)``).
        """
        batch, height, width = self._check_pair(left, right, max_disparity)
        rows = self._rows_per_chunk(height)
        if rows >= height:
            check_volume_out(out, left, max_disparity)  # (volume_in_chunks checks its own)
            volume = self.volume_from_descriptors(
                self.embed_whole(left, "left"), self.embed_whole(right, "right"), max_disparity
            )
            if out is None:
                return volume
            out.copy_(volume.permute(0, 2, 3, 1))
            return out.permute(0, 3, 1, 2)
        return self.volume_in_chunks(left, right, max_disparity, rows, out=out)

    def volume_in_chunks(
        self,
        left: torch.Tensor,
        right: torch.Tensor,
        max_disparity: int,
        rows: int,
        embed_rows: Callable[[torch.Tensor, str, int, int], torch.Tensor] | None = None,
        out: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """:meth:`cost_volume` in chunks of ``rows`` rows (no autograd): each chunk embedded, compared and
        written into one preallocated volume (``out`` where given, see :meth:`cost_volume`), so only the volume
        itself (``B H W (D+1)`` floats) grows with the image and a chunk's descriptors stay in cache.
        ``embed_rows(image, side, r0, r1)`` gives rows ``r0..r1-1`` of an image's descriptors
        ``(B, F, r1 - r0, W)``: the metric's own by default, or another engine's tower
        (``ssdm_lightning.inference.onnx_towers``)."""
        embed_rows = self._embed_rows if embed_rows is None else embed_rows
        batch, _, height, width = left.shape
        check_volume_out(out, left, max_disparity)
        out = left.new_empty(batch, height, width, max_disparity + 1) if out is None else out
        for r0 in range(0, height, rows):
            r1 = min(height, r0 + rows)
            fl = embed_rows(left, "left", r0, r1)
            fr = embed_rows(right, "right", r0, r1)
            self.write_band(fl, fr, max_disparity, out[:, r0:r1])
        return out.permute(0, 3, 1, 2)

    def write_band(self, fl: torch.Tensor, fr: torch.Tensor, max_disparity: int, out: torch.Tensor) -> None:
        """Write the similarities of descriptor rows ``(B, F, h, W)`` x2 into ``out`` ``(B, h, W, D+1)`` (the
        volume's layout before its permute; no autograd): a row chunk of :meth:`cost_volume`."""
        for b in range(fl.shape[0]):  # out[b] is contiguous: the band can be written straight into it
            lines_l = fl[b].permute(1, 0, 2)  # (h, F, W): a view of channels-last maps
            lines_r = fr[b].permute(1, 0, 2)
            self._similarity_into(lines_l, lines_r, max_disparity, out[b])

    def _similarity_into(self, ref: torch.Tensor, pos: torch.Tensor, max_disparity: int, out: torch.Tensor) -> None:
        """Write ``similarity(ref, pos, D)`` into ``out`` ``(N, W, D+1)`` (inference); subclasses may fuse."""
        out.copy_(self.similarity(ref, pos, max_disparity))

    def _rows_band(self, fl: torch.Tensor, fr: torch.Tensor, max_disparity: int) -> torch.Tensor:
        """Band of every row of descriptor maps ``(B, F, h, W)`` x2 -> ``(B, h, W, D+1)``."""
        batch, feats, rows, width = fl.shape
        # (B, F, h, W) -> (B*h, F, W): a view when the maps are channels-last
        lines_l = fl.permute(0, 2, 1, 3).reshape(batch * rows, feats, width)
        lines_r = fr.permute(0, 2, 1, 3).reshape(batch * rows, feats, width)
        band = self.similarity(lines_l, lines_r, max_disparity)  # (B*h, W, D+1)
        return band.reshape(batch, rows, width, max_disparity + 1)
