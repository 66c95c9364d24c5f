"""Topic names of the deployment (DESIGN.md, "Topics"). Every message carries its simulator step."""

MAP = "/map"  # ground truth, map QoS, for viewers
STATUS = "/exploration_status"  # std_msgs/String JSON {step, coverage, done, ...}, map QoS
READY_STEP = 0xFFFFFFFF  # AgentAction.step of the start-up handshake


def agent_ns(k: int) -> str:
    return f"/agent_{k}"


def local_map(k: int) -> str:
    return f"{agent_ns(k)}/local_map"


def transmission_map(k: int) -> str:
    return f"{agent_ns(k)}/transmission_map"


def pose(k: int) -> str:
    return f"{agent_ns(k)}/pose"


def action(k: int) -> str:
    return f"{agent_ns(k)}/action"


def global_map(k: int) -> str:
    return f"{agent_ns(k)}/global_map"
