"""Learning and evaluation on the simulator, in concept packages (torch; mlflow in tracking)."""
