"""What a D-MARL robot runs: the agent node, its brain, policy inference, frontier candidates, checkpoint loading."""
