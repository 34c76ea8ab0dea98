"""mpcgen: embedded MPC code generator for the aerial tree-pruning robot."""
__version__ = "0.1.0"
