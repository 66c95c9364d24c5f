"""ROS domain ids for tests: each call claims a free id the way `dmarl launch` does (`ros.claim_run_domain`,
through ROS 2's domain_coordinator), held until the test process ends, so tests never cross-talk with each other, with a
second pytest process or with a launch running on the machine."""

from dmarl_msgs_py import ros

TEST_DOMAINS = ros.RUN_DOMAINS  # the ids whose ports stay below the ephemeral range (dmarl_msgs_py.ros)
_held: list[ros.DomainClaim] = []


def fresh_domain() -> int:
    """A domain id of RUN_DOMAINS that no other process of the project holds, and not handed out before here."""
    claim = ros.claim_run_domain(TEST_DOMAINS)
    _held.append(claim)
    return claim.domain
