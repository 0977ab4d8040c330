"""The robust adaptive controller and what a bench needs around it: pure math."""

from rac_native import activate

__path__ = activate(__name__, __path__)
