"""Controllers and training for flutter-env: LQR baselines and Stable-Baselines3 agents.

``agents`` imports :mod:`flutter_env`, never the reverse. torch and
stable-baselines3 are imported only by the training modules.
"""

__all__: list[str] = []
