"""Figures: time plots, top view of the train in the mine, animation."""
