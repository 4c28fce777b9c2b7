"""The error types every layer raises for bad input.

Each message names the thing (a file path where there is one), the problem, and the fix, on one
line, so the command line can print it as it is and exit with status 2.
"""


class EasyrigError(ValueError):
    """Bad input that the user can fix. The command line prints ``str(err)`` and exits with 2."""


class MeshError(EasyrigError):
    """A mesh that cannot be read or is unusable (missing, empty, NaN, a point cloud, ...)."""


class RigFileError(EasyrigError):
    """A rig file (.glb) that cannot be read or does not hold an easyrig rig."""
