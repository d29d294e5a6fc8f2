"""The discrete action set shared by every filter, environment and agent.

Image coordinates: a state is a pixel ``(row, col)``; row 0 is the top of the depth image, so NORTH
decreases the row. One action of the environments is five of these one-pixel moves.
"""

from __future__ import annotations

import torch

NORTH, SOUTH, EAST, WEST = 0, 1, 2, 3
NUM_MOVES = 4
MOVES_PER_ACTION = 5  # pixel moves per environment action (and per action of a recorded walk)
ACTION_NAMES = ("NORTH", "SOUTH", "EAST", "WEST")

# (d_row, d_col) of one pixel move, indexed by action.
MOVE_DELTAS: tuple[tuple[int, int], ...] = ((-1, 0), (1, 0), (0, 1), (0, -1))


def move_deltas(device: torch.device | str | None = None, dtype: torch.dtype = torch.long) -> torch.Tensor:
    """``(4, 2)`` tensor of ``(d_row, d_col)`` per action."""
    return torch.tensor(MOVE_DELTAS, device=device, dtype=dtype)
