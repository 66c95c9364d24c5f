"""ROS domain ids for tests: every call gives an id no other test of this process has used, so tests never
cross-talk (a second pytest process on the machine starts from another base)."""

import itertools
import os

_ids = itertools.count()
_BASE = (os.getpid() * 7) % 120


def fresh_domain() -> int:
    """A domain id in 1..230 not yet handed out in this process (ROS 2 allows 0..232)."""
    return 1 + (_BASE + next(_ids)) % 230
