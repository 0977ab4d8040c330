"""The CAN database and its codec: the one definition of every frame."""

from rac_native import activate

__path__ = activate(__name__, __path__)
