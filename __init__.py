"""muscleplan: from an expert's movement to a muscle-driven plan this user's body can carry out.

The stages are subpackages, imported on demand::

    from muscleplan import capture, retarget, plan, sim
    import muscleplan.sim as sim

``capture`` reads recordings, ``retarget`` fits the bodies and keyframes, ``sim`` is the batched
musculoskeletal simulator, ``plan`` the A* planner, ``pipeline`` the stage hand-offs and ``cli``
the command line. Errors meant for the user are ``muscleplan.errors.InputError`` and its kin.
"""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("muscleplan")
except _metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
