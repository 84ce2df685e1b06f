"""Training: the policy network, losses, BC anchors, self-play PPO and its environment (torch)."""
