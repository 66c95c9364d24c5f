"""D-MARL policies, trainer, checkpoints, evaluation, agent node and the dmarl command line."""
