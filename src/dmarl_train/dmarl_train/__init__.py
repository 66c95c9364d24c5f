"""The D-MARL trainers (HAPPO over primitive actions; imitation, ES and HAPPO over frontier targets), their run
plumbing and rollout workers (in this process or Ray actors). A workstation install, never a robot's."""
