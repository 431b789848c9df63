"""drive-irl planner: scenarios, feature maps, the vehicle model, demonstrations and the Warp planner.

Importing this package does not import Warp; the modules that launch kernels do.
"""

__version__ = "0.1.0"
