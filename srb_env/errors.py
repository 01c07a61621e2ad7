"""Errors shared by the layers that read users' files (BVH, clips)."""


class MotionFormatError(ValueError):
    """A motion file that cannot be read; the message names the file and the frame or line."""
