"""The flightrl dataset: a LeRobot v3.0 dataset with a flightrl schema and flight metadata."""
