"""What both CAN nodes (the controller, the simulator) share: bus plumbing and timing.

``factory``: open a bus from a config; ``receive``: read it without one's own echoes;
``spin``: the lockstep receive's spin policy; ``rate``: the fixed-rate ticker; ``clock``: the
virtual clock of deterministic tests; ``modes``: real time or lockstep; ``errors``: the
project's exception hierarchy.
Below ``bench`` and ``sim_bus``; imports neither.
"""
