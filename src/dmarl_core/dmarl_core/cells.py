"""Cell values of the grid contract (DESIGN.md): the paper's internal encoding, one home for every module.

Maps are int8 arrays (H, W) indexed [y, x]. Ground truth uses FREE / OCCUPIED; local and global maps add
UNKNOWN. A transmission map marks AGENT_IN_RANGE at the cell of every agent within r_c (itself included) and
NO_AGENT elsewhere. The wire encoding (0 / 100 / -1) lives in dmarl_msgs_py.grid.
"""

FREE, OCCUPIED, UNKNOWN = 0, 1, 2
NO_AGENT, AGENT_IN_RANGE = 0, 1
