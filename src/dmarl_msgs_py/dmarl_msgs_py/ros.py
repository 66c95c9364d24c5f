"""The ROS 2 process rules of the project, in one place: loopback-only discovery by default, the domain id,
rclpy start-up without rclpy's own signal handlers (our nodes stop their loops cleanly on SIGINT/SIGTERM),
and `spin_until`, the loop every node waits in.

Every process the project starts runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless the user set another
range: with it Fast DDS addresses only 127.0.0.1; without it, it multicasts on every interface.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NoReturn

from .exit_codes import ExitCode

DISCOVERY_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "OFF", "SYSTEM_DEFAULT")
MAX_DOMAIN_ID = 232  # ROS 2's limit for Fast DDS ports


def domain_id(value: int | str | None = None) -> int:
    """A checked domain id: `value`, else ROS_DOMAIN_ID, else 0. ValueError names a bad one."""
    source = "domain"
    if value is None:
        value, source = os.environ.get("ROS_DOMAIN_ID", "").strip() or "0", "ROS_DOMAIN_ID"
    try:
        number = int(value)
    except (TypeError, ValueError):
        raise ValueError(f"{source} must be an integer 0..{MAX_DOMAIN_ID}, got {value!r}") from None
    if not 0 <= number <= MAX_DOMAIN_ID:
        raise ValueError(f"{source} must be in 0..{MAX_DOMAIN_ID}, got {number}")
    return number


# the ids a run may hold: 1..100, what ROS 2's own `domain_coordinator` hands out (so our runs and a user's ROS tests
# on the same machine never share an id). Their DDS ports (7400 + 250 x id + 11 + 2 x participant, for up to 50
# participants on a host) all lie below Linux's ephemeral range (32768-60999), so no outgoing connection of
# another process can take a port a participant needs (ROS 2's guidance for Linux: 0-101 are safe); 0 stays the
# user's default
RUN_DOMAINS = range(1, 101)


class DomainClaim:
    """A domain id held for one run, released when the run ends (or the process dies): two runs started on one
    machine never share a domain. Held by `domain_coordinator` (a socket bound to port 32768 + id)."""

    def __init__(self, domain: int, holder) -> None:
        self.domain, self._holder = domain, holder

    def release(self) -> None:
        if self._holder is not None:
            # no exception is ever thrown into the coordinator's generator: it would catch an OSError of ours
            # and try to hand out a second id
            self._holder.__exit__(None, None, None)
            self._holder = None


def claim_run_domain(candidates: range = RUN_DOMAINS) -> DomainClaim:
    """A free domain id of `candidates` (a part of 1..100), held for this process through ROS 2's
    `domain_coordinator`: the same ids, held the same way, as launch_testing and ament's isolated tests use."""
    from domain_coordinator import domain_id

    wanted = [d for d in candidates if d in RUN_DOMAINS]
    if not wanted:
        raise ValueError(f"domain ids {candidates.start}..{candidates.stop - 1} are outside 1..100")
    order = iter(wanted)
    holder = domain_id(selector=lambda: next(order, wanted[-1]))
    try:
        return DomainClaim(holder.__enter__(), holder)
    except RuntimeError:
        raise RuntimeError(f"every domain id in {wanted[0]}..{wanted[-1]} is held by a running launch or "
                           "test") from None


FASTDDS_PROFILE_FILE = Path(__file__).with_name("fastdds_profile.xml")  # 50 ms writer heartbeat (the file says why)
PROFILE_ENVS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
PROFILE_DEFAULT_FILES = ("DEFAULT_FASTRTPS_PROFILES.xml", "DEFAULT_FASTDDS_PROFILES.xml")  # read from the cwd


def loopback_environment(base: Mapping[str, str] | None = None, domain: int | None = None) -> dict[str, str]:
    """The environment for a child ROS process: the caller's, with LOCALHOST discovery unless a range was set,
    Fast DDS as middleware, the project's Fast DDS profile unless one is set or in the working folder, and
    `domain` as ROS_DOMAIN_ID when given."""
    env = dict(os.environ if base is None else base)
    env.setdefault(DISCOVERY_ENV, "LOCALHOST")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if not any(env.get(name) for name in PROFILE_ENVS) and not any(Path(f).is_file() for f in PROFILE_DEFAULT_FILES):
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(FASTDDS_PROFILE_FILE)
    if domain is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id(domain))
    return env


def hosts_environment(domain: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of a node on a host of `dmarl launch --hosts`: SUBNET discovery (the host's one subnet is
    the run's bridge), UDP only (a robot's computer shares no memory with another's), Fast DDS, `domain`."""
    env = loopback_environment(base, domain)
    env[DISCOVERY_ENV] = "SUBNET"
    env["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
    env.pop("ROS_STATIC_PEERS", None)
    return env


def ensure_loopback() -> None:
    """Apply `loopback_environment` to this process (before rclpy.init)."""
    rng = os.environ.get(DISCOVERY_ENV, "LOCALHOST")
    if rng not in DISCOVERY_RANGES:
        raise ValueError(f"{DISCOVERY_ENV} must be one of {DISCOVERY_RANGES}, got {rng!r}")
    os.environ.update(loopback_environment())


class Stopper:
    """SIGINT / SIGTERM set a flag that the nodes' loops check (rclpy's own handlers are off, so a signal never
    raises inside a callback and every node can still write its results)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal_name = ""
        self.interrupting = False  # while True a signal also raises KeyboardInterrupt (a start-up has no loop)
        self._previous: dict[int, Any] = {}  # what signal.signal returned: a handler, SIG_DFL or SIG_IGN

    def install(self) -> Stopper:
        def handler(signum, _frame):
            self.signal_name = signal.Signals(signum).name
            self.event.set()
            if self.interrupting:
                raise KeyboardInterrupt

        for signum in (signal.SIGINT, signal.SIGTERM):
            self._previous[signum] = signal.signal(signum, handler)
        return self

    def restore(self) -> None:
        """Put back the handlers that were there before `install` (a library call must not keep them)."""
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous.clear()

    @property
    def stopping(self) -> bool:
        return self.event.is_set()


def init(args: list[str] | None = None, domain: int | None = None):
    """rclpy.init for a project process: loopback discovery, checked domain id, no rclpy signal handlers."""
    ensure_loopback()
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.context.Context()
    rclpy.init(args=args, context=context, domain_id=domain_id(domain),
               signal_handler_options=SignalHandlerOptions.NO)
    return context


def executor_for(node):
    """A single-threaded executor on the node's own context, with the node added."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    return executor


def take_all(executor) -> int:
    """Hand the messages already queued on the executor's subscriptions to their callbacks, without building a
    wait set per message (the executor's spin_once costs about 0.2 ms each; a lockstep step carries a dozen
    messages per node). One pass takes at most a queue's depth from each subscription, in turn, so a topic that
    is flooded faster than its messages are handled never starves the others, nor the caller's loop. Returns how
    many were handled."""
    from rclpy.subscription import Subscription

    handled = 0
    for node in executor.get_nodes():
        for sub in node.subscriptions:
            for _ in range(max(1, sub.qos_profile.depth)):
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    break
                if sub._callback_type is Subscription.CallbackType.MessageOnly:
                    sub.callback(taken[0])
                else:
                    sub.callback(*taken)
                handled += 1
    return handled


def spin_until(executor, cond: Callable[[], bool] | None, timeout_s: float | None,
               stop: Callable[[], bool] = lambda: False) -> bool:
    """Run callbacks until cond() (True), `timeout_s` passes or stop() (False). `cond` None: until the time.
    Queued messages are taken directly (`take_all`); the executor waits (timers, services) when none is left."""
    end = None if timeout_s is None else time.monotonic() + timeout_s
    while not stop():
        if cond is not None and cond():
            return True
        if take_all(executor):
            continue
        left = None if end is None else end - time.monotonic()
        if left is not None and left <= 0:
            return False
        executor.spin_once(timeout_sec=0.05 if left is None else min(0.05, left))
    return cond() if cond is not None else False


def flush_publishers(node, timeout_s: float = 3.0) -> bool:
    """Wait (at most `timeout_s` in all) until every reliable message this node published is acknowledged by the
    readers matched with it, so a process that exits right after its last message does not take it along (a
    recorder that is still writing receives the tail of the run). False if some were not acknowledged in time."""
    import time

    from rclpy.duration import Duration

    end = time.monotonic() + timeout_s
    acked = True
    for publisher in node.publishers:
        left = max(0.0, end - time.monotonic())
        acked &= publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
    return acked


def max_rss_mib() -> float:
    """This process's peak resident memory (MiB), as a node reports it in its result."""
    import resource

    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)  # Linux reports KiB


def cpu_seconds() -> float:
    """CPU time (user + system, all threads) this process has used so far."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_SELF)
    return round(usage.ru_utime + usage.ru_stime, 2)


def leave_process(code: int) -> NoReturn:
    """End a node's process now with `code`, its output flushed. Its results are written by then, and the
    interpreter's own finalization (torch's and numba's modules) costs a second or more on a busy machine: a node
    stopped by SIGTERM must be gone sooner than that."""
    import sys

    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def exit_at_deadline(seconds: float, code: int) -> bool:
    """Arm a timer that ends the process with `code` after `seconds`, whatever Python is doing: the kernel's timer
    calls libc's `_exit` on a thread of its own, so it fires even while a C call (Fast DDS tearing down a writer
    matched with a dead peer) holds the GIL, when neither a Python thread's timeout nor a signal handler can run.
    False where the platform has no POSIX timers (the caller's own timeout is all there is)."""
    import ctypes

    class TimeSpec(ctypes.Structure):
        _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]

    class ITimerSpec(ctypes.Structure):
        _fields_ = [("it_interval", TimeSpec), ("it_value", TimeSpec)]

    class SigEvent(ctypes.Structure):  # struct sigevent with SIGEV_THREAD: 64 bytes on Linux
        _fields_ = [("sigev_value", ctypes.c_void_p), ("sigev_signo", ctypes.c_int), ("sigev_notify", ctypes.c_int),
                    ("function", ctypes.c_void_p), ("attribute", ctypes.c_void_p), ("_pad", ctypes.c_int * 8)]

    sigev_thread, clock_monotonic = 2, 1
    try:
        libc = ctypes.CDLL(None)
        event = SigEvent(sigev_value=code, sigev_notify=sigev_thread,
                         function=ctypes.cast(libc._exit, ctypes.c_void_p).value)
        timer = ctypes.c_void_p()
        if libc.timer_create(clock_monotonic, ctypes.byref(event), ctypes.byref(timer)) != 0:
            return False
        whole = int(seconds)
        when = ITimerSpec(it_value=TimeSpec(whole, int((seconds - whole) * 1e9)))
        return libc.timer_settime(timer, 0, ctypes.byref(when), None) == 0
    except (AttributeError, OSError):
        return False


def close_and_exit(nodes: list, context, code: int, timeout_s: float = 5.0) -> NoReturn:
    """Destroy the nodes, shut rclpy down and end the process with `code` (`leave_process`). Fast DDS can block for
    tens of seconds while it tears down endpoints matched with a peer that died (a SIGKILLed agent): results are
    written before this is called, so past `timeout_s`, or on SIGINT or SIGTERM meanwhile, the process leaves
    without waiting for it (`exit_at_deadline` where the teardown holds the GIL)."""
    import rclpy

    def teardown() -> None:
        for node in nodes:
            flush_publishers(node)
            node.destroy_node()
        rclpy.shutdown(context=context)

    def leave(*_signal) -> None:
        leave_process(code)

    if threading.current_thread() is threading.main_thread():  # a signal now: leave at once, the results are out
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, leave)
    # the teardown may hold the GIL while it blocks (then the join below never returns, nor a signal handler runs)
    exit_at_deadline(timeout_s + 0.5, code)
    worker = threading.Thread(target=teardown, daemon=True)
    worker.start()
    worker.join(timeout_s)
    leave_process(code)


def start_node(prog: str, args: list[str] | None, make_node: Callable, errors: tuple = (ValueError, OSError)):
    """The start of a node's main(): signal handlers, rclpy.init with the ROS arguments, then `make_node(context,
    stopper)`. Returns (node, context, stopper), or ExitCode.BAD_INPUT after printing `prog: error: ...` when the
    arguments, parameters or files are bad. A signal meanwhile ends the process (exit code 130)."""
    import sys

    import rclpy

    stopper = Stopper().install()
    try:
        context = init(sys.argv if args is None else args)
    except ValueError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    stopper.interrupting = True  # loading a policy, declaring parameters: stopped at once by a signal
    try:
        return make_node(context, stopper), context, stopper
    except errors as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        rclpy.shutdown(context=context)
        return ExitCode.BAD_INPUT
    except KeyboardInterrupt:
        print(f"{prog}: interrupted ({stopper.signal_name or 'SIGINT'}) while starting", file=sys.stderr)
        rclpy.shutdown(context=context)
        leave_process(ExitCode.INTERRUPTED)
    finally:
        stopper.interrupting = False
