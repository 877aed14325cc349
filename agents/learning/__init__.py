"""Learned control: configs, training, policies, wrappers, the SB3 adapter of the native vector env, run folders.

torch and Stable-Baselines3 are imported only by these modules (and only where they train or load).
"""

__all__: list[str] = []
