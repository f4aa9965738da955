"""FIFO experience replay (flashbax item buffer) shared by every off-policy learner."""

from __future__ import annotations

import flashbax as fbx


def make_replay(capacity: int, min_size: int, batch_size: int, add_batch: bool = True):
    """A FIFO buffer of single transitions; ``add`` takes a leading batch axis of envs.

    Transitions are whole pytrees (env states included), so a learner can recompute any
    observation or mask it needs from the stored states instead of the buffer knowing about it.
    """
    return fbx.make_item_buffer(
        max_length=capacity,
        min_length=min_size,
        sample_batch_size=batch_size,
        add_batches=add_batch,
    )
