"""Moved: the frame collectors live in :mod:`trl_staterep.data.frames` (``data/`` owns
everything on disk). These names stay importable from here.
"""

from trl_staterep.data.frames import FrameSink, collect_frames, open_complete_dataset

__all__ = ["FrameSink", "collect_frames", "open_complete_dataset"]
