"""RL baselines and the comparison; stable-baselines3 and torch are imported only where used."""
