"""Named QoS profiles (ROS 2 Jazzy defaults) and topic naming."""

from cyclonedds.qos import Policy, Qos
from cyclonedds.util import duration

PROFILES = ("default", "map", "sensor", "record")


def profile(name: str, user_data: bytes | None = None) -> Qos:
    """default: reliable, volatile, keep-last 10; map: reliable, transient-local, keep-last 1;
    sensor: best-effort, keep-last 5; record: reliable, volatile, keep-last 1000."""
    if name == "default":
        policies = [Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.Durability.Volatile,
                    Policy.History.KeepLast(10)]
    elif name == "map":
        policies = [Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.Durability.TransientLocal,
                    Policy.History.KeepLast(1)]
    elif name == "record":  # a recorder: reliable with a deep history, so a busy recorder loses nothing
        policies = [Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.Durability.Volatile,
                    Policy.History.KeepLast(1000)]
    elif name == "sensor":
        policies = [Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(5)]
    else:
        raise ValueError(f"unknown QoS profile {name!r}; known: {PROFILES}")
    if user_data:
        policies.append(Policy.Userdata(user_data))
    return Qos(*policies)


def resolve_topic(name: str, namespace: str = "/") -> str:
    """ROS name resolution: absolute names stay, relative ones go under the node's namespace."""
    if not name or any(c.isspace() for c in name) or "//" in name:
        raise ValueError(f"invalid topic name {name!r}")
    if name.startswith("/"):
        return name
    ns = namespace.rstrip("/")
    return f"{ns}/{name}" if ns else f"/{name}"


def dds_topic(full_name: str) -> str:
    """ROS topic /a/b -> DDS topic rt/a/b."""
    if not full_name.startswith("/"):
        raise ValueError(f"expected an absolute topic name, got {full_name!r}")
    return "rt" + full_name
