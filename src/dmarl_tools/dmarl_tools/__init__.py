"""D-MARL tools: the `dmarl` command line, results, reliability study and benchmarks (not robot runtime)."""
