"""Learning: networks, agents, replay with HER, the trainer and policy files. Knows nothing of the CLI."""
