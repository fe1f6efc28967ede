"""The RL baselines: training (stable-baselines3, sb3-contrib), checkpoints, the agent file format,
the shipped agents, the recipe and its report. stable-baselines3 and torch are imported only where
used. Imports no application wing."""
