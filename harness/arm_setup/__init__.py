"""Everything an arm file needs derived, with one command (``simppi-arm``, docs/arms.md): the checks, a start pose,
eq. 34's self-collision network trained in NumPy (``collision_net``) and the link spheres, written into the user's
folder with a report (``pipeline``; ``cli`` is the command line).
"""

from .collision_net import NetSettings, SelfCollisionNet, calibrate, metrics, train_arm_network, train_numpy
from .pipeline import Settings, StartSettings, StepFailed, setup_arm

__all__ = ["NetSettings", "SelfCollisionNet", "Settings", "StartSettings", "StepFailed", "calibrate", "metrics",
           "setup_arm", "train_arm_network", "train_numpy"]
