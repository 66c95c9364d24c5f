"""The private channel between the simulator and the radio of a run on hosts (`dmarl launch --hosts`): a socket the
launcher's station creates and hands to the simulator's process only, so no one else on the network can cut,
open or stall the radio's links. Lines of JSON: the simulator sends {"step": t, "pairs": [[i, j], ...]} (the direct
links of step t, i < j within r_c) when they change; the radio answers {"applied": t} once they are in force."""

from __future__ import annotations

import json

MAX_LINE_BYTES = 1 << 20  # 10⁴ pairs and more; a longer line is not the simulator's


def links_line(step: int, pairs: list[tuple[int, int]]) -> bytes:
    return (json.dumps({"step": int(step), "pairs": [[int(i), int(j)] for i, j in pairs]}) + "\n").encode()


def parse_links_line(line: bytes, num_agents: int) -> tuple[int, list[tuple[int, int]]]:
    """(step, pairs) of a links line; ValueError naming what is wrong."""
    try:
        doc = json.loads(line)
        step, raw = int(doc["step"]), doc["pairs"]
        pairs = [(int(i), int(j)) for i, j in raw]
    except (ValueError, TypeError, KeyError) as exc:
        raise ValueError(f"bad links line ({exc})") from None
    if step < 0 or not all(0 <= i < j < num_agents for i, j in pairs) or len(set(pairs)) != len(pairs):
        raise ValueError(f"bad links line: step {step}, pairs must be distinct i < j in 0..{num_agents - 1}")
    return step, pairs


def applied_line(step: int) -> bytes:
    return (json.dumps({"applied": int(step)}) + "\n").encode()


def parse_applied_line(line: bytes) -> int:
    try:
        return int(json.loads(line)["applied"])
    except (ValueError, TypeError, KeyError) as exc:
        raise ValueError(f"bad applied line ({exc})") from None


class LineReader:
    """Whole lines from a socket, as they come (a partial line waits for the rest)."""

    def __init__(self, sock):
        self.sock, self.buffer = sock, b""

    def read(self) -> list[bytes] | None:
        """The lines that are complete after one recv; None once the other end has closed."""
        data = self.sock.recv(65536)
        if not data:
            return None
        self.buffer += data
        *lines, self.buffer = self.buffer.split(b"\n")
        if len(self.buffer) > MAX_LINE_BYTES:
            raise ValueError(f"a line of more than {MAX_LINE_BYTES} bytes")
        return [line for line in lines if line.strip()]
