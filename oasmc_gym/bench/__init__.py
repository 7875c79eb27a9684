"""The benchmark: classical controllers and PPO compared on the paper's plants."""
