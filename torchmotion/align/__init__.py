"""torchmotion.align: formatting demonstrations (DESIGN.md section 4): DTW segmentation, local time warping,
NLAAF / DBA averaging."""

from torchmotion.align.segment import Match, segment

__all__ = ["Match", "segment"]
