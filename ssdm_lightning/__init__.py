"""ssdm's Lightning side: the LightningModule (``module``), learning strategies (``strategies``), metrics,
the MC-CNN stereo pipeline (``pipeline``), callbacks, writers and the ``ssdm`` command (``cli``).

Builds on ``zoo`` (networks) and ``datamodules`` (data), which never import it. Submodules are imported on
use, so ``import ssdm_lightning`` stays light.
"""
