"""Trajectory optimization: the problem, its transcriptions, standard problems."""
