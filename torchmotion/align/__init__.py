"""torchmotion.align: formatting demonstrations (DESIGN.md section 4): DTW segmentation, local time warping,
NLAAF / DBA averaging."""

from torchmotion.align.align_demos import METHODS, AlignedDemos, align_demos
from torchmotion.align.dba import dba
from torchmotion.align.ltw import LTWResult, local_time_warp
from torchmotion.align.modules import SoftDTW
from torchmotion.align.nlaaf import nlaaf, resample_linear
from torchmotion.align.segment import Match, segment
from torchmotion.align.warp import warp_from_params

__all__ = [
    "METHODS",
    "AlignedDemos",
    "LTWResult",
    "Match",
    "SoftDTW",
    "align_demos",
    "dba",
    "local_time_warp",
    "nlaaf",
    "resample_linear",
    "segment",
    "warp_from_params",
]
