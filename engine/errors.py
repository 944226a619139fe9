"""Errors a user can fix: each prints as one line naming the file and the problem."""


class DanyError(Exception):
    """Base of errors caused by input the user gave (files, flags, devices)."""


class MotionFormatError(DanyError):
    """A motion file (BVH, .npz, AIST-M) that cannot be read as 24 joints over time."""


class AudioError(DanyError):
    """Audio that cannot be read or a sound device that cannot be opened."""


class CheckpointError(DanyError):
    """A checkpoint that is corrupt, of another kind, or does not fit its config."""


class UserError(DanyError):
    """A mistake in how a command was called (an option, a path); printed as one line, exit status 2."""
