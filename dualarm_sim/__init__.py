"""dualarm: two AL5A arms handing a DUPLO block over to reach any pose.

Importing the package registers the Gymnasium envs under the `dualarm/` namespace.
It never imports torch, training or hardware.
"""

from dualarm_sim.config import CellConfig, load_config
from dualarm_sim.errors import ConfigError, DualarmError

__all__ = ["CellConfig", "ConfigError", "DualarmError", "load_config"]
