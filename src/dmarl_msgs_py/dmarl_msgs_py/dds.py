"""The one place that creates DDS participants: loopback-only unless the user asks for a wider range.

Loopback configuration (what ROS 2 Jazzy's ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST does with Cyclone):
interface `lo`, AllowMulticast false, ParticipantIndex auto, MaxAutoParticipantIndex 32, peer 127.0.0.1.
A wider range is used only when asked: ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET or discovery_range="subnet".
"""

import os

from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.qos import Policy, Qos

LOOPBACK_XML = (
    "<CycloneDDS><Domain Id=\"any\"><General><Interfaces><NetworkInterface name=\"lo\"/></Interfaces>"
    "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers>"
    "</Discovery></Domain></CycloneDDS>"
)
RANGES = ("localhost", "subnet")
_domains: dict[int, tuple[Domain, str]] = {}


def domain_id_from_env() -> int:
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"ROS_DOMAIN_ID must be an integer 0..232, got {text!r}") from None
    if not 0 <= value <= 232:
        raise ValueError(f"ROS_DOMAIN_ID must be in 0..232, got {value}")
    return value


def discovery_range_from_env() -> str:
    text = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip().upper()
    if text == "SUBNET":
        return "subnet"
    if text in ("", "LOCALHOST", "OFF", "SYSTEM_DEFAULT"):
        return "localhost"  # our default is loopback, whatever ROS's is
    raise ValueError(f"ROS_AUTOMATIC_DISCOVERY_RANGE must be LOCALHOST or SUBNET, got {text!r}")


def make_participant(domain_id: int | None = None, discovery_range: str | None = None) -> DomainParticipant:
    """A participant on `domain_id` (default ROS_DOMAIN_ID, else 0) with USER_DATA enclave=/;."""
    domain_id = domain_id_from_env() if domain_id is None else int(domain_id)
    rng = discovery_range_from_env() if discovery_range is None else discovery_range
    if rng not in RANGES:
        raise ValueError(f"discovery_range must be one of {RANGES}, got {rng!r}")
    if domain_id not in _domains:
        # The Domain object pins this configuration for every participant of the process on that id.
        config = LOOPBACK_XML if rng == "localhost" else "<CycloneDDS><Domain Id=\"any\"/></CycloneDDS>"
        _domains[domain_id] = (Domain(domain_id, config), rng)
    elif _domains[domain_id][1] != rng:
        raise ValueError(f"domain {domain_id} is already configured for {_domains[domain_id][1]!r} in this process")
    return DomainParticipant(domain_id, qos=Qos(Policy.Userdata(b"enclave=/;")))


def configured_range(domain_id: int) -> str | None:
    """The discovery range this process configured for a domain (None if none yet)."""
    entry = _domains.get(domain_id)
    return entry[1] if entry else None
