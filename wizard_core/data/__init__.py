"""Demonstration datasets (LeRobotDataset v3) and their recorded episode splits."""
