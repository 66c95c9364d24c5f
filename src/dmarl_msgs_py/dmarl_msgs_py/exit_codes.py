"""The one table of exit codes: every node (simulator, agent) and the `dmarl` command use it, and no code means two
things (README, "Exit codes")."""

from enum import IntEnum


class ExitCode(IntEnum):
    OK = 0  # the run or the command finished cleanly
    FAILED = 1  # `dmarl`: no run or no result (refused, interrupted, a process failed); the message says why
    BAD_INPUT = 2  # a bad argument, parameter or file, named on stderr before anything ran
    STARTUP_TIMEOUT = 3  # a node: the simulator or its peers were not matched within startup_timeout
    SIMULATOR_GONE = 4  # an agent: the simulator's observations stopped (sim_timeout) before the run's end
    RESULT_NOT_WRITTEN = 5  # a node: the run finished but its result file could not be written
    DISTURBED = 6  # `dmarl launch`: the run finished but was disturbed (metrics.json "disturbed" says by what)
    INTERRUPTED = 130  # stopped by SIGINT or SIGTERM (128 + SIGINT, as a shell reports it)
