"""Errors of the ROS layer that the CLI reports without importing ROS."""


class BagError(ValueError):
    """A bag that cannot be analysed or repaired (the reason is the message)."""
