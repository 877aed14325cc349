"""What one step of N wings is: settings, the episode kernel, sensors, actuators, gusts, uncertainty.

- :mod:`~flutter_env.plant.config`: :class:`EnvConfig`, every keyword of the environment declared once;
- :mod:`~flutter_env.plant.kernel`: episode starts and the step of one or N wings;
- :mod:`~flutter_env.plant.linear`: the linear plant a controller designs on;
- :mod:`~flutter_env.plant.sensors`, :mod:`~flutter_env.plant.actuators`,
  :mod:`~flutter_env.plant.gusts`, :mod:`~flutter_env.uncertainty`: the parts.
"""

from flutter_env.plant.config import EnvConfig
from flutter_env.plant.linear import LinearModel

__all__ = ["EnvConfig", "LinearModel"]
