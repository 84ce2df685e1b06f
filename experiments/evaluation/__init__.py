"""Closed-loop evaluation of policies: rollouts, episode records and statistics, realism, videos."""
