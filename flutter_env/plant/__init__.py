"""What one step of N wings is: settings, episode starts, the step matrix, the step, sensors, actuators, gusts.

- :mod:`~flutter_env.plant.config`: :class:`EnvConfig`, every keyword of the environment declared once;
- :mod:`~flutter_env.plant.starts`: the random episode starts (both environments draw them alike);
- :mod:`~flutter_env.plant.layout`: the layout of a step and its step matrix ``F`` (the linear parts);
- :mod:`~flutter_env.plant.kernel`: the plant of one configuration (matrices, linear model, option checks);
- :mod:`~flutter_env.plant.step`: the step of N wings, each part defined once (compiled);
- :mod:`~flutter_env.plant.batch`: N wings' episodes (the single env is a batch of one);
- :mod:`~flutter_env.plant.prefetch`: per-episode plants built ahead in batches;
- :mod:`~flutter_env.plant.linear`: the linear plant a controller designs on;
- :mod:`~flutter_env.plant.sensors`, :mod:`~flutter_env.plant.actuators`,
  :mod:`~flutter_env.plant.gusts`, :mod:`~flutter_env.uncertainty`: the parts.
"""

from flutter_env.plant.config import EnvConfig
from flutter_env.plant.linear import LinearModel

__all__ = ["EnvConfig", "LinearModel"]
