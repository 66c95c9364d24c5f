"""ROS domain ids for tests: each call claims a free id with the same lock files `dmarl launch` uses
(`ros.claim_run_domain`), held until the test process ends, so tests never cross-talk with each other, with a
second pytest process or with a launch running on the machine."""

from dmarl_msgs_py import ros

TEST_DOMAINS = range(1, 233)  # ROS 2 allows 0..232; 0 stays the user's default
_held: list[ros.DomainClaim] = []


def fresh_domain() -> int:
    """A domain id in 1..232 that no other process of the project holds, and not handed out before here."""
    claim = ros.claim_run_domain(TEST_DOMAINS)
    _held.append(claim)
    return claim.domain
