"""Timing defaults of the lockstep protocol, one home for the nodes' parameters and the launcher's flags."""

ACTION_TIMEOUT_S = 5.0  # the simulator waits this long for an agent's action before the agent counts as absent
EXCHANGE_TIMEOUT_S = 0.5  # an agent waits this long for a partner's map in one relay round
OBSERVATION_RESEND_S = 0.5  # an agent not heard from this long gets its observation again (it may have been lost)
SIM_TIMEOUT_S = 3.0  # an agent exits when the simulator has been silent this long
RADIO_SIM_TIMEOUT_S = 15.0  # the same for a robot on its own host (`--hosts`): a radio dropout of seconds is survived
STARTUP_TIMEOUT_S = 60.0  # the simulator and the agents wait this long for each other at start-up
