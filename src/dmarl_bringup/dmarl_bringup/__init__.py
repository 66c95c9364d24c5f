"""Brings a D-MARL team up: the parameterised launch file and its params file, `dmarl launch`'s processes on
loopback or on one network host per robot, and the run's recording."""
