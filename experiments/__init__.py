"""Learning: policies, losses, trainers, evaluation, tracking (torch; the only users of mlflow)."""
